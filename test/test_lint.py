"""ruff (ruff.toml: line length 99) over the repository and mypy --strict (setup.cfg) on the
package (the ROS-free core and, through robopocket_ros/nodes and robopocket_ros/msg_adapters,
the nodes and the message adapters), run from the venv as CI runs them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.prefix) / 'bin'


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=ROOT, env=dict(os.environ), capture_output=True,
                          text=True, timeout=600)


def test_ruff_is_clean() -> None:
    proc = _run(str(BIN / 'ruff'), 'check', '--no-fix', '.')
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_mypy_strict_is_clean_on_core_adapters_and_nodes() -> None:
    proc = _run(str(BIN / 'mypy'), 'robopocket_ros')
    assert proc.returncode == 0, proc.stdout + proc.stderr
