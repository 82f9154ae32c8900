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


@pytest.mark.timeout(180)
def test_up_prints_the_phone_and_dashboard_links_and_they_answer(
        tmp_path: Path, ros_env: dict[str, str]) -> None:
    from conftest import free_port

    port = free_port()
    up = subprocess.Popen(
        [sys.executable, '-c', 'from robopocket_ros.cli import main; main()', 'up',
         '--nodes', 'phone_bridge', '--host', '127.0.0.1', '--port', str(port),
         '--token', 'lab-token', '--log-dir', str(tmp_path / 'logs')],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert up.stdout is not None
        lines = []
        while not lines or lines[-1] != 'Ctrl-C stops every node.':
            line = up.stdout.readline()
            assert line, f'robopocket up ended early: {"".join(lines)}'
            lines.append(line.rstrip('\n'))
        block = {k.strip(): v.strip() for k, _, v in (x.partition(':  ') for x in lines)
                 if v}
        assert block['phone link'] == f'http://127.0.0.1:{port}/#token=lab-token'
        assert block['dashboard'] == f'http://127.0.0.1:{port}/dashboard#token=lab-token'
        assert block['logs'] == str(tmp_path / 'logs')
        import urllib.request
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f'http://127.0.0.1:{port}/dashboard',
                                            timeout=5) as page:
                    assert page.status == 200
                    break
            except OSError:
                assert time.monotonic() < deadline, 'the dashboard never answered'
                time.sleep(0.5)
        assert (tmp_path / 'logs' / 'phone_bridge.log').is_file()
    finally:
        up.send_signal(signal.SIGINT)
        assert up.wait(timeout=60) == 0
