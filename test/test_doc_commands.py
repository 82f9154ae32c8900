"""Every ``robopocket`` command line in README.md and docs/ (fenced code blocks) names a
subcommand and options the command has, with documented choices it accepts; the
concrete ones (no placeholders) run and succeed in a scratch folder."""

from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from robopocket_ros.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, '-c', 'from robopocket_ros.cli import main; main()']
OPTION = re.compile(r'--[a-z][a-z0-9-]*')
CONCRETE = re.compile(r'^[a-z0-9_.:/= -]+$')
"""A line with no placeholder (CAPITALS), optional part ([…]), alternative (|) or ellipsis."""


def _doc_lines() -> list[tuple[str, str]]:
    """(file, command line) of every ``robopocket …`` line in a fenced block, continuation
    lines joined and a trailing comment cut."""
    found = []
    for path in [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]:
        for block in re.findall(r'```[a-z]*\n(.*?)```', path.read_text('utf8'), re.S):
            for line in block.replace('\\\n', ' ').splitlines():
                line = line.split('  #')[0].strip()
                line = line.removeprefix('.venv/bin/')
                if line.startswith('robopocket '):
                    found.append((path.name, line))
    return found


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


LINES = _doc_lines()


def test_the_docs_hold_command_lines_to_check() -> None:
    assert len(LINES) > 25


@pytest.mark.parametrize(('where', 'line'), LINES, ids=[f'{w}:{i}' for i, (w, _) in
                                                       enumerate(LINES)])
def test_a_documented_command_line_names_what_the_command_has(where: str, line: str) -> None:
    subparsers = _subparsers()
    words = line.split()
    assert words[1] in subparsers, f'{where}: no subcommand {words[1]!r} in {line!r}'
    sub = subparsers[words[1]]
    known = sub._option_string_actions
    for option in OPTION.findall(line):
        assert option in known, f'{where}: robopocket {words[1]} has no {option}: {line!r}'
    for option, values in re.findall(r'(--[a-z][a-z0-9-]*) ([a-z_]+(?:\|[a-z_]+)+)', line):
        choices = known[option].choices
        if choices is not None:
            for value in values.split('|'):
                assert value in choices, f'{where}: {option} {value} is refused: {line!r}'


CONCRETE_LINES = [(w, line) for w, line in LINES
                  if CONCRETE.match(line) and '...' not in line]


def test_some_documented_lines_are_concrete() -> None:
    assert any('cert' in line for _, line in CONCRETE_LINES)


@pytest.mark.parametrize(('where', 'line'), CONCRETE_LINES,
                         ids=[f'{w}:{i}' for i, (w, _) in enumerate(CONCRETE_LINES)])
def test_a_concrete_documented_command_runs(where: str, line: str, tmp_path: Path) -> None:
    """In a scratch folder that is also HOME, with what the lines name there: an empty
    default data root and a bridge parameter file with a token."""
    import os

    import yaml

    words = shlex.split(line)[1:]
    if words[0] == 'topics':
        pytest.skip('needs a ROS graph: test/test_cli_ros_tools.py runs it against one')
    (tmp_path / 'robopocket_data').mkdir()
    params = yaml.safe_load((ROOT / 'config' / 'phone_bridge.yaml').read_text('utf8'))
    params['phone_bridge']['ros__parameters']['bridge']['token'] = 'SECRET'
    (tmp_path / 'my_bridge.yaml').write_text(yaml.safe_dump(params))
    proc = subprocess.run([*CLI, *words], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, check=False, env={**os.environ, 'HOME': str(tmp_path)})
    assert proc.returncode == 0, f'{where}: {line!r}: {proc.stderr}'
