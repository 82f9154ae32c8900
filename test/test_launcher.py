"""The launcher's nodes never outlive it, even when it is SIGKILLed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

LAUNCHER = textwrap.dedent('''
    import sys, time
    from pathlib import Path
    from robopocket_ros.util.launcher import Supervisor, default_spec
    supervisor = Supervisor([default_spec('validator')], log_dir=Path(sys.argv[1]))
    supervisor.start()
    print(supervisor.processes['validator'].pid, flush=True)
    time.sleep(600)
''')


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f'/proc/{pid}/stat') as stat:  # a zombie has exited and waits for init
        return stat.read().rsplit(')', 1)[1].split()[0] != 'Z'


@pytest.mark.timeout(120)
def test_a_sigkilled_launcher_takes_its_nodes_with_it(tmp_path: Path,
                                                      ros_env: dict[str, str]) -> None:
    launcher = subprocess.Popen([sys.executable, '-c', LAUNCHER, str(tmp_path)], env=ros_env,
                                stdout=subprocess.PIPE, text=True)
    try:
        assert launcher.stdout is not None
        node = int(launcher.stdout.readline())
        deadline = time.monotonic() + 60
        while 'validator' not in (tmp_path / 'validator.log').read_text(errors='replace'):
            assert _alive(node) and time.monotonic() < deadline, 'the node did not start'
            time.sleep(0.2)
        assert _alive(node)
        launcher.send_signal(signal.SIGKILL)
        launcher.wait(timeout=10)
        deadline = time.monotonic() + 20
        while _alive(node):
            assert time.monotonic() < deadline, f'node {node} outlived its SIGKILLed launcher'
            time.sleep(0.2)
    finally:
        if launcher.poll() is None:
            launcher.kill()
