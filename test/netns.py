"""Hosts as Linux network namespaces on one Linux bridge, for the multi-host tests and bench.

A :class:`Network` makes a switch namespace holding a bridge and one namespace per
:class:`Host`, joined to the switch by a veth pair (``eth0`` inside the host, addresses
10.231.X.Y/24 only inside these namespaces, ``lo`` up). Processes run inside a host with
``ip netns exec`` and the environment every rclpy process there needs: UDP only (between
namespaces of one kernel Fast DDS would take shared memory, which crosses no link), the
network's ROS_DOMAIN_ID and discovery by static peers
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` + ``ROS_STATIC_PEERS`` listing every host;
``discovery='subnet'`` uses ``SUBNET`` and a multicast route instead, which works as well).
:meth:`Host.link_down` unplugs the host's cable (its switch port goes down).

Names carry this process's pid (``rp<pid>x<k>-...``); a network left behind by a killed run
(its processes and namespaces) is deleted by the next run (:func:`sweep`) or by
``python test/netns.py clean``. A network deletes everything it made in
:meth:`Network.close`, also at exit: its processes (SIGINT, then SIGKILL, then whatever
else runs in its namespaces) and its namespaces (the veths and the bridge go with them).
Needs root and ``ip``; :func:`unavailable` says why not where it cannot work.
"""

from __future__ import annotations

import atexit
import itertools
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

ROOT = Path(__file__).resolve().parent.parent
PYTHON = Path(sys.executable)
"""This python (the venv's), run directly: its bootstrap .pth re-executes it once at start
with the same pid, so the pid ``ip netns exec`` started is the process to signal."""
_NAME = re.compile(r'rp(\d+)x(\d+)-')
_COUNT = itertools.count()


class NetnsError(RuntimeError):
    """A namespace command failed."""


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run ``ip ARGS``; NetnsError with its stderr if it fails and ``check``."""
    done = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)
    if check and done.returncode != 0:
        raise NetnsError(f'ip {" ".join(args)}: {done.stderr.strip()}')
    return done


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if sys.platform != 'linux':
        return 'not Linux'
    if shutil.which('ip') is None:
        return 'no `ip` command (install iproute2)'
    if os.geteuid() != 0:
        return 'not root (making network namespaces needs root)'
    probe = f'rp{os.getpid()}x{next(_COUNT)}-probe'
    try:
        ip('netns', 'add', probe)
        ip('-n', probe, 'link', 'add', 'br0', 'type', 'bridge')
    except (NetnsError, OSError, subprocess.TimeoutExpired) as exc:
        return f'cannot create a network namespace with a bridge ({exc})'
    finally:
        ip('netns', 'del', probe, check=False)
    return None


def sweep() -> list[str]:
    """Delete the namespaces of runs whose process is gone; returns their names."""
    done = ip('netns', 'list', check=False)
    gone = []
    for line in done.stdout.splitlines():
        name = line.split(' ', 1)[0]
        match = _NAME.match(name)
        if match is None or Path(f'/proc/{match.group(1)}').exists():
            continue
        _delete(name)
        gone.append(name)
    return gone


def _delete(ns: str) -> None:
    """SIGKILL whatever still runs in ``ns`` (a namespace lives on while a process is in
    it), then delete it."""
    for pid in ip('netns', 'pids', ns, check=False).stdout.split():
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass
    ip('netns', 'del', ns, check=False)


class Host:
    """One host: a namespace joined to the network's switch."""

    def __init__(self, network: Network, name: str, index: int) -> None:
        self.network = network
        self.name = name
        self.ns = f'{network.prefix}-{name}'
        self.ip = f'{network.subnet}.{index + 2}'
        self.port = f'{network.prefix}s{index}'
        """The switch's side of this host's cable."""
        self.processes: list[subprocess.Popen[bytes]] = []
        self._logs: list[IO[bytes]] = []

    def env(self, extra: Mapping[str, str] | None = None) -> dict[str, str]:
        """The environment of an rclpy process on this host."""
        env = dict(os.environ)
        env.update(FASTDDS_BUILTIN_TRANSPORTS='UDPv4',
                   ROS_DOMAIN_ID=str(self.network.domain_id),
                   ROS_LOG_DIR=str(self.network.log_dir / 'ros'),
                   PYTHONUNBUFFERED='1')
        env.pop('ROS_LOCALHOST_ONLY', None)
        if self.network.discovery == 'subnet':
            env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
            env.pop('ROS_STATIC_PEERS', None)
        else:
            env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
            env['ROS_STATIC_PEERS'] = ';'.join(h.ip for h in self.network.hosts)
        env.update(extra or {})
        return env

    def argv(self, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside this host."""
        return ['ip', 'netns', 'exec', self.ns, *argv]

    def run(self, argv: Sequence[str], timeout: float = 60.0,
            env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess[str]:
        """Run a command here to its end."""
        return subprocess.run(self.argv(argv), env=self.env(env), cwd=ROOT,
                              capture_output=True, text=True, timeout=timeout)

    def popen(self, argv: Sequence[str], log: str, env: Mapping[str, str] | None = None,
              stdin: int | None = None, stdout: int | None = None,
              ) -> subprocess.Popen[bytes]:
        """Start a process here in its own process group; stderr (and stdout unless given)
        go to ``<log_dir>/<log>.log``. It is stopped by :meth:`stop` or the network's close."""
        out = (self.network.log_dir / f'{log}.log').open('ab')
        self._logs.append(out)
        proc = subprocess.Popen(self.argv(argv), env=self.env(env), cwd=ROOT, stdin=stdin,
                                stdout=out if stdout is None else stdout, stderr=out,
                                start_new_session=True)
        self.processes.append(proc)
        return proc

    def python(self, args: Sequence[str], log: str, env: Mapping[str, str] | None = None,
               stdin: int | None = None, stdout: int | None = None,
               ) -> subprocess.Popen[bytes]:
        """The venv's python with ``args`` here (cwd: the checkout)."""
        return self.popen([str(PYTHON), *args], log, env, stdin, stdout)

    def node(self, name: str, params: Mapping[str, str], env: Mapping[str, str] | None = None,
             ) -> subprocess.Popen[bytes]:
        """``python -m robopocket_ros.nodes.<name>`` with its config/<name>.yaml and
        ``params``; its log is ``<host>-<name>.log``."""
        args = ['-m', f'robopocket_ros.nodes.{name}', '--ros-args', '--params-file',
                str(ROOT / 'config' / f'{name}.yaml')]
        for key, value in params.items():
            args += ['-p', f'{key}:={value}']
        return self.python(args, f'{self.name}-{name}', env)

    def link_down(self) -> None:
        """Unplug this host: its switch port goes down (the host sees no carrier)."""
        ip('-n', self.network.switch, 'link', 'set', self.port, 'down')

    def link_up(self) -> None:
        """Plug it back in."""
        ip('-n', self.network.switch, 'link', 'set', self.port, 'up')

    def stop(self, proc: subprocess.Popen[bytes] | None = None,
             grace_s: float = 10.0) -> dict[int, int]:
        """SIGINT ``proc`` (default: every process started here), SIGKILL after ``grace_s``;
        returns the exit codes by pid."""
        procs = [proc] if proc is not None else list(self.processes)
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGKILL, 5.0)):
            alive = [p for p in procs if p.poll() is None]
            for p in alive:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait_s
            for p in alive:
                try:
                    p.wait(max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        return {p.pid: int(p.returncode) for p in procs if p.returncode is not None}

    def close_logs(self) -> None:
        """Close the log files of this host's processes."""
        for out in self._logs:
            out.close()
        self._logs.clear()


class Network:
    """A switch and the hosts on it; ``close()`` deletes all of it (also at exit)."""

    def __init__(self, domain_id: int = 42, discovery: str = 'peers',
                 log_dir: Path | None = None) -> None:
        if discovery not in ('peers', 'subnet'):
            raise ValueError(f"discovery must be 'peers' or 'subnet', not {discovery!r}")
        self.prefix = f'rp{os.getpid()}x{next(_COUNT)}'
        self.subnet = f'10.231.{random.SystemRandom().randrange(256)}'
        self.domain_id = domain_id
        self.discovery = discovery
        self.log_dir = log_dir or Path(tempfile.mkdtemp(prefix=f'{self.prefix}-'))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.switch = f'{self.prefix}-sw'
        self.hosts: list[Host] = []
        self._made: list[str] = []
        atexit.register(self.close)
        try:
            self._make(self.switch)
            ip('-n', self.switch, 'link', 'add', 'br0', 'type', 'bridge')
            ip('-n', self.switch, 'link', 'set', 'br0', 'up')
        except BaseException:
            self.close()
            raise

    def _make(self, ns: str) -> None:
        ip('netns', 'add', ns)
        self._made.append(ns)
        ip('-n', ns, 'link', 'set', 'lo', 'up')

    def add(self, name: str) -> Host:
        """A new host on the switch, its link up."""
        host = Host(self, name, len(self.hosts))
        try:
            self._make(host.ns)
            ip('link', 'add', host.port, 'netns', self.switch, 'type', 'veth', 'peer', 'name',
               'eth0', 'netns', host.ns)
            ip('-n', self.switch, 'link', 'set', host.port, 'master', 'br0', 'up')
            ip('-n', host.ns, 'addr', 'add', f'{host.ip}/24', 'dev', 'eth0')
            ip('-n', host.ns, 'link', 'set', 'eth0', 'up')
            if self.discovery == 'subnet':
                ip('-n', host.ns, 'route', 'add', '224.0.0.0/4', 'dev', 'eth0')
        except BaseException:
            self.close()
            raise
        self.hosts.append(host)
        return host

    def host(self, name: str) -> Host:
        """The host called ``name``."""
        return next(h for h in self.hosts if h.name == name)

    def close(self) -> None:
        """Stop every process, delete every namespace (idempotent)."""
        for host in self.hosts:
            host.stop(grace_s=5.0)
            host.close_logs()
        for ns in reversed(self._made):
            _delete(ns)
        self._made.clear()
        atexit.unregister(self.close)

    def __enter__(self) -> Network:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


if __name__ == '__main__':
    if sys.argv[1:] == ['clean']:
        print('\n'.join(sweep()) or 'nothing left behind')
    else:
        sys.exit('usage: python test/netns.py clean')
