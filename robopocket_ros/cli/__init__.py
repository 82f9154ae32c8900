"""The ``robopocket`` command: one subcommand module per verb in this package.

Each subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``; heavy imports (torch, rclpy) stay inside ``run`` so ``--help`` is fast
(option choices come from the core's Literals through :class:`LiteralChoices`, imported only
when argparse needs them). Errors go to stderr in one line; the exit code is 2 for bad input
(argparse's own errors, :class:`UsageError` and a data root's DamagedFileError), 1 for any
other RobopocketError or OSError (a failure while running), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import NoReturn, get_args, overload

from robopocket_ros.cli.errors import UsageError
from robopocket_ros.dataset.errors import DamagedFileError
from robopocket_ros.domain.errors import RobopocketError

SUBCOMMANDS: tuple[str, ...] = ('up', 'demo', 'study', 'train', 'phone', 'pair', 'cert',
                                'eval', 'episodes', 'export', 'rig', 'param', 'topics',
                                'layout')
BAD_INPUT = 2
FAILURE = 1


class LiteralChoices(Sequence[str]):
    """The values of the Literal ``name`` of core module ``module``, as argparse choices;
    the module is imported only when argparse checks a value or prints this option's help."""

    def __init__(self, module: str, name: str) -> None:
        self.module = module
        self.name = name

    @functools.cached_property
    def values(self) -> tuple[str, ...]:
        """The Literal's values."""
        return tuple(get_args(getattr(importlib.import_module(self.module), self.name)))

    @overload
    def __getitem__(self, index: int) -> str: ...

    @overload
    def __getitem__(self, index: slice) -> Sequence[str]: ...

    def __getitem__(self, index: int | slice) -> str | Sequence[str]:
        return self.values[index]

    def __len__(self) -> int:
        return len(self.values)


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (exit 2), pointing at --help."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: MESSAGE (see PROG --help)`` and exit 2."""
        self.exit(BAD_INPUT, f'{self.prog}: {message} (see {self.prog} --help)\n')


def whole_number(low: int, high: int) -> Callable[[str], int]:
    """An argparse ``type``: a whole number in ``low … high`` (argparse says which is not)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not a whole number') from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f'{value} is outside {low} … {high}')
        return value

    parse.__name__ = f'whole number {low} … {high}'
    return parse


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = OneLineParser(
        prog='robopocket',
        description='RoboPocket: phone-based data collection and instant policy iteration.',
    )
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True,
                                parser_class=OneLineParser)
    for name in SUBCOMMANDS:
        module: ModuleType = importlib.import_module(f'robopocket_ros.cli.{name}')
        sub_parser = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(sub_parser)
        sub_parser.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``robopocket`` console script (exit codes: module docstring)."""
    args = build_parser().parse_args(argv)
    try:
        code = int(args._run(args))
    except KeyboardInterrupt:
        code = 130
    except (RobopocketError, OSError) as exc:
        print(f'robopocket {args.command}: {exc}', file=sys.stderr)
        code = BAD_INPUT if isinstance(exc, (UsageError, DamagedFileError)) else FAILURE
    sys.exit(code)
