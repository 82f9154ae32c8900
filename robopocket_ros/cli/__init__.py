"""The ``robopocket`` command: one subcommand module per verb in this package.

Each subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``; heavy imports (torch, rclpy) stay inside ``run`` so ``--help`` is fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType

SUBCOMMANDS: tuple[str, ...] = ('up', 'demo', 'train', 'phone', 'eval', 'episodes')


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog='robopocket',
        description='RoboPocket: phone-based data collection and instant policy iteration.',
    )
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name in SUBCOMMANDS:
        module: ModuleType = importlib.import_module(f'robopocket_ros.cli.{name}')
        sub_parser = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(sub_parser)
        sub_parser.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``robopocket`` console script."""
    args = build_parser().parse_args(argv)
    try:
        code = int(args._run(args))
    except KeyboardInterrupt:
        code = 130
    sys.exit(code)
