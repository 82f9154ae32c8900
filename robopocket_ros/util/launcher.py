"""Start robopocket nodes as child processes and stop them cleanly (``robopocket up``)."""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import IO

from robopocket_ros.util.paths import config_file

LOG = logging.getLogger(__name__)

ALL_NODES: tuple[str, ...] = (
    'phone_bridge', 'validator', 'inference', 'trainer', 'dataset_writer',
)
"""The nodes a lab runs on one machine (bag_replay is run by hand for offline PI)."""

NODES: tuple[str, ...] = (*ALL_NODES, 'bag_replay', 'policy_runner', 'sim_robot',
                          'rig_aligner')
"""Every node the package ships (``robopocket up --nodes`` takes any of them)."""

DATA_ROOT_NODES: tuple[str, ...] = ('dataset_writer', 'trainer')
"""The nodes with a ``data_root`` parameter (``robopocket up --data-root``, launch arg)."""


PR_SET_PDEATHSIG = 1
"""prctl(2) option: the signal a child gets when the thread that started it dies."""


def _die_with_parent(parent_pid: int) -> None:
    """In the forked child before exec: SIGTERM when the launcher dies, even by SIGKILL.

    A node must not outlive its launcher: orphaned nodes stay on their DDS domain and are
    heard by whatever runs there next. The signal survives the exec (and the wheels'
    bootstrapper re-exec); a launcher that died before this ran is caught by its pid."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0 or os.getppid() != parent_pid:
        os._exit(1)


@dataclass(frozen=True)
class NodeSpec:
    """One node process: its executable name, parameter file and parameter overrides."""

    name: str
    params_file: Path
    overrides: Mapping[str, str] = field(default_factory=dict)

    def argv(self) -> list[str]:
        """The command line: ``python -m robopocket_ros.nodes.<name> --ros-args ...``."""
        args = [sys.executable, '-m', f'robopocket_ros.nodes.{self.name}', '--ros-args',
                '--params-file', str(self.params_file)]
        for key, value in self.overrides.items():
            args += ['-p', f'{key}:={value}']
        return args


def default_spec(name: str, overrides: Mapping[str, str] | None = None,
                 params_dir: Path | None = None) -> NodeSpec:
    """The spec of a node with its parameter file ``<name>.yaml`` from ``params_dir`` when
    it holds one, else from config/."""
    own = None if params_dir is None else params_dir / f'{name}.yaml'
    path = own if own is not None and own.is_file() else config_file(f'{name}.yaml')
    return NodeSpec(name, path, dict(overrides or {}))


class Supervisor:
    """Owns the node processes; stops all of them when one dies or on request.

    Nodes get SIGTERM when the thread that started them dies, so start (and restart) them
    from a thread that lives as long as they should, such as the main thread."""

    def __init__(self, specs: Sequence[NodeSpec], env: Mapping[str, str] | None = None,
                 log_dir: Path | None = None) -> None:
        self._specs = list(specs)
        self._env = dict(os.environ if env is None else env)
        self._log_dir = log_dir
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []

    def start(self) -> None:
        """Start every node in its own process group (so Ctrl-C reaches us first)."""
        for spec in self._specs:
            self._launch(spec)

    def _launch(self, spec: NodeSpec) -> None:
        out = None
        if self._log_dir is not None:
            self._log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self._log_dir / f'{spec.name}.log', 'ab')  # closed in stop()
            self._logs.append(out)
        self.processes[spec.name] = subprocess.Popen(
            spec.argv(), env=self._env, stdout=out, stderr=subprocess.STDOUT if out else None,
            start_new_session=True, preexec_fn=partial(_die_with_parent, os.getpid()),
        )
        LOG.info('started %s (pid %d)', spec.name, self.processes[spec.name].pid)

    def restart(self, name: str) -> None:
        """Start a node again after it exited (or was killed); the others keep running."""
        proc = self.processes[name]
        if proc.poll() is None:
            raise RuntimeError(f'{name} is still running (pid {proc.pid})')
        self._launch(next(s for s in self._specs if s.name == name))

    def first_exit(self) -> tuple[str, int] | None:
        """A node that has exited, with its return code, or None while all run."""
        for name, proc in self.processes.items():
            code = proc.poll()
            if code is not None:
                return name, code
        return None

    def wait(self, poll_s: float = 0.2) -> tuple[str, int]:
        """Block until some node exits; return its name and code."""
        while True:
            exited = self.first_exit()
            if exited is not None:
                return exited
            time.sleep(poll_s)

    def stop(self, grace_s: float = 10.0) -> dict[str, int]:
        """SIGINT every node, escalate to SIGTERM then SIGKILL; return the exit codes."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 3.0),
                            (signal.SIGKILL, 3.0)):
            alive = [p for p in self.processes.values() if p.poll() is None]
            if not alive:
                break
            for proc in alive:
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait_s
            for proc in alive:
                try:
                    proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    LOG.warning('%s did not stop on %s', proc.args, sig.name)
        for log in self._logs:
            log.close()
        self._logs.clear()
        return {name: int(p.returncode) for name, p in self.processes.items()
                if p.returncode is not None}
