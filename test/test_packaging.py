"""Packaging: colcon build (plain and --symlink-install) as ``ros2 run`` sees it, the
``robopocket`` command, the launch file and the ./run and .ci/run scripts.

``ros2 run robopocket_ros X`` resolves ``get_package_prefix('robopocket_ros')`` through
AMENT_PREFIX_PATH, then runs the executable ``X`` under ``<prefix>/lib/robopocket_ros/``.
The wheels keep their own ament index under the venv's share/, so AMENT_PREFIX_PATH holds
the install prefix (from ``source install/setup.bash``) and the venv prefix.
"""

from __future__ import annotations

import ast
import os
import py_compile
import re
import signal
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from conftest import spin_until
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from robopocket_ros.cli import SUBCOMMANDS
from robopocket_ros.util.launcher import ALL_NODES

ROOT = Path(__file__).resolve().parent.parent
VENV = Path(sys.prefix)
PACKAGE = 'robopocket_ros'
BUILD_FLAGS = {'plain': [], 'symlink': ['--symlink-install']}
RUN_NODE_PREFERENCE = ('validator', 'dataset_writer', 'phone_bridge', 'inference', 'trainer',
                       'bag_replay')
"""Which node the run test starts: the first whose module exists (lightest first)."""


def console_scripts() -> dict[str, str]:
    """``name -> module:function`` of every console script setup.py declares."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = ast.literal_eval(value)
                    return dict(tuple(part.strip() for part in e.split('=', 1))
                                for e in entries)
    raise AssertionError('setup.py declares no console_scripts')


class Workspace(NamedTuple):
    """A colcon install of this repository and the environment a lab would run it in."""

    mode: str
    base: Path
    install: Path
    env: dict[str, str]


def _sourced_env(setup_bash: Path) -> dict[str, str]:
    out = subprocess.run(['bash', '-c', f'source "{setup_bash}" && env -0'], env=dict(
        os.environ), capture_output=True, check=True, timeout=30).stdout.decode()
    env = dict(item.split('=', 1) for item in out.split('\0') if '=' in item)
    env['AMENT_PREFIX_PATH'] = f"{env['AMENT_PREFIX_PATH']}{os.pathsep}{VENV}"
    return env


@pytest.fixture(scope='module', params=sorted(BUILD_FLAGS))
def workspace(request: pytest.FixtureRequest,
              tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    mode = request.param
    base = tmp_path_factory.mktemp(f'colcon_{mode}')
    colcon = VENV / 'bin' / 'colcon'
    assert colcon.read_text().splitlines()[0] == f'#!{VENV}/bin/python', \
        'colcon must be the venv\'s own (its interpreter becomes the executables\' shebang)'
    proc = subprocess.run(
        [str(colcon), '--log-base', str(base / 'log'), 'build', *BUILD_FLAGS[mode],
         '--base-paths', str(ROOT), '--build-base', str(base / 'build'),
         '--install-base', str(base / 'install')],
        env=dict(os.environ), capture_output=True, text=True, timeout=180, cwd=base)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    install = base / 'install'
    return Workspace(mode, base, install, _sourced_env(install / 'setup.bash'))


def test_ros2_run_resolves_every_console_script(workspace: Workspace,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('AMENT_PREFIX_PATH', workspace.env['AMENT_PREFIX_PATH'])
    prefix = Path(get_package_prefix(PACKAGE))
    assert prefix == workspace.install / PACKAGE
    lib = prefix / 'lib' / PACKAGE
    executables = {p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK)}
    assert executables == set(console_scripts())
    for name in executables:
        assert (lib / name).read_text().splitlines()[0] == f'#!{VENV}/bin/python', name


def test_share_holds_package_xml_config_launch_and_index_marker(
    workspace: Workspace, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv('AMENT_PREFIX_PATH', workspace.env['AMENT_PREFIX_PATH'])
    share = Path(get_package_share_directory(PACKAGE))
    assert share == workspace.install / PACKAGE / 'share' / PACKAGE
    assert (share / 'package.xml').read_bytes() == (ROOT / 'package.xml').read_bytes()
    for folder, pattern in (('config', '*.yaml'), ('config', '*.urdf'),
                            ('launch', '*.launch.py')):
        sources = sorted((ROOT / folder).glob(pattern))
        installed = sorted((share / folder).glob(pattern))
        assert [p.name for p in installed] == [p.name for p in sources], folder
        for src, dst in zip(sources, installed, strict=True):
            assert dst.read_bytes() == src.read_bytes(), dst
    assert (share / 'launch' / 'robopocket.launch.py').is_file()
    marker = (workspace.install / PACKAGE / 'share' / 'ament_index' / 'resource_index' /
              'packages' / PACKAGE)
    assert marker.is_file()


def test_installed_python_packages_are_the_ones_imported(workspace: Workspace) -> None:
    code = ('import importlib.util, robopocket_ros\n'
            'from robopocket_ros import msg_adapters, nodes\n'
            'from robopocket_ros.nodes import validator\n'
            'from robopocket_ros.util.paths import share_dir\n'
            'for m in (msg_adapters, nodes, validator, robopocket_ros): print(m.__file__)\n'
            'print([n for n in ("nodes", "msg_adapters") if importlib.util.find_spec(n)])\n'
            'print(share_dir())')
    out = subprocess.run([str(VENV / 'bin' / 'python'), '-c', code], env=workspace.env,
                         cwd=workspace.base, capture_output=True, text=True, timeout=60,
                         check=True).stdout
    *modules, top_level, share = out.splitlines()
    for path in modules:
        assert Path(path).is_relative_to(workspace.base), path
    assert top_level == '[]', 'nodes and msg_adapters are installed only under robopocket_ros'
    # A copied install finds its share/ through the ament index; a symlinked one resolves
    # to the source checkout (where config/ lives next to the code).
    expected = (workspace.install / PACKAGE / 'share' / PACKAGE if workspace.mode == 'plain'
                else ROOT)
    assert Path(share) == expected


def test_the_install_carries_the_web_phone(workspace: Workspace) -> None:
    code = ('from robopocket_ros.web import WebSite\n'
            'site = WebSite.packaged()\n'
            'for path in site.paths: print(path, len(site.lookup(path).body))')
    out = subprocess.run([str(VENV / 'bin' / 'python'), '-c', code], env=workspace.env,
                         cwd=workspace.base, capture_output=True, text=True, timeout=60,
                         check=True).stdout
    served = dict(line.rsplit(' ', 1) for line in out.splitlines())
    sources = sorted((ROOT / PACKAGE / 'web' / 'static').iterdir())
    assert sources
    for src in sources:
        assert served['/' + src.name] == str(src.stat().st_size), src.name
    assert served['/'] == served['/index.html']


def test_robopocket_help_runs_from_the_install(workspace: Workspace) -> None:
    exe = workspace.install / PACKAGE / 'lib' / PACKAGE / 'robopocket'
    proc = subprocess.run([str(exe), '--help'], env=workspace.env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for name in SUBCOMMANDS:
        assert name in proc.stdout


def test_a_node_runs_from_the_install_and_stops_on_sigint(
    workspace: Workspace, ros_context: Context, executor: SingleThreadedExecutor,
    ros_env: dict[str, str],
) -> None:
    available = [n for n in RUN_NODE_PREFERENCE if (ROOT / 'nodes' / f'{n}.py').is_file()]
    if not available:
        pytest.skip('no node module exists yet under nodes/ (robopocket --help ran instead)')
    name = available[0]
    share = workspace.install / PACKAGE / 'share' / PACKAGE
    args = [str(workspace.install / PACKAGE / 'lib' / PACKAGE / name), '--ros-args']
    if (share / 'config' / f'{name}.yaml').is_file():
        args += ['--params-file', str(share / 'config' / f'{name}.yaml')]
    env = dict(workspace.env, ROS_DOMAIN_ID=ros_env['ROS_DOMAIN_ID'],
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        observer = Node('packaging_observer', context=ros_context)
        executor.add_node(observer)
        spin_until(executor, lambda: name in observer.get_node_names() or
                   proc.poll() is not None, timeout=30.0, what=f'{name} to join the graph')
        assert proc.poll() is None, f'{name} exited early'
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=20)
        output = proc.stdout.read().decode() if proc.stdout else ''
        assert code == 0, output
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_robopocket_help_lists_every_subcommand() -> None:
    proc = subprocess.run([str(VENV / 'bin' / 'robopocket'), '--help'], capture_output=True,
                          text=True, timeout=60, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    listed = re.findall(r'^    (\S+)(?:  |$)', proc.stdout, flags=re.MULTILINE)
    assert listed == list(SUBCOMMANDS)


def test_launch_file_compiles_and_starts_every_node(tmp_path: Path) -> None:
    path = ROOT / 'launch' / 'robopocket.launch.py'
    py_compile.compile(str(path), doraise=True, cfile=str(tmp_path / 'launch.pyc'))
    tree = ast.parse(path.read_text())
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
    imported = {alias.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                and n.module == 'robopocket_ros.util.launcher' for alias in n.names}
    assert 'ALL_NODES' in imported
    assert set(ALL_NODES) <= set(console_scripts())


def test_run_script_is_executable_and_ci_runs_its_test_command() -> None:
    run = ROOT / 'run'
    assert os.access(run, os.X_OK) and os.access(ROOT / '.ci' / 'run', os.X_OK)
    usage = subprocess.run([str(run)], capture_output=True, text=True, timeout=30)
    assert usage.returncode == 2
    assert './run demo' in usage.stderr and './run test' in usage.stderr
    ci_lines = [line.strip() for line in (ROOT / '.ci' / 'run').read_text().splitlines()]
    assert 'exec ./run test' in ci_lines
