"""A child process that runs this process's policies: the model host of the inference node.

Python threads share one interpreter lock. In the inference node, the ROS executor thread
turns every stream message of every phone (hundreds a second) into Python objects; a
model running in another thread of that process must win the lock back after each of the
many short C calls of a DDIM loop, and waits up to the interpreter's switch interval
(5 ms) each time. ``bench/gil_contention.py`` measures it: one busy Python thread beside
the model made queries several times slower at the median and far worse at the 95th
percentile. In a process of its own, the model's Python never waits for the node's.

:class:`PolicyHost` owns the child. :meth:`PolicyHost.load` builds a checkpoint there and
returns a :class:`HostedPolicy`, which answers ``predict`` and ``sample`` like a
:class:`~robopocket_ros.policy.policy.DiffusionPolicy` (same seeds, same outputs).
Queries and builds travel on separate pipes, served by separate threads of the child, so
a compiler run never holds up a query in the pipe. A child that dies (a native crash) is
started again at the next call, and the live models are rebuilt there on eager torch
(a compiled backend is the likely culprit); the call that saw the death fails with
:class:`ModelHostError`.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import threading
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.context import SpawnProcess
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from robopocket_ros.domain.observation import Observation
from robopocket_ros.policy.config import PolicyConfig
from robopocket_ros.policy.errors import CheckpointError, ModelHostError, PolicyError

LOG = logging.getLogger(__name__)
START_TIMEOUT_S = 120.0
"""How long the child may take to import torch and answer its first call."""
_ERRORS: dict[str, type[PolicyError]] = {'checkpoint': CheckpointError, 'policy': PolicyError}


@dataclass(frozen=True)
class _Built:
    """What the child reports about a policy it built."""

    config: PolicyConfig
    version: str | None
    device: str
    backend: str


class HostedPolicy:
    """A policy built in the model process; ``predict`` and ``sample`` as DiffusionPolicy's.
    Dropping the last reference frees it in the child (at the host's next build)."""

    def __init__(self, host: PolicyHost, key: int, built: _Built) -> None:
        self._host = host
        self.key = key
        self.config = built.config
        self.version = built.version
        self.device = torch.device(built.device)
        self.backend = built.backend
        weakref.finalize(self, host.release_later, key)

    def predict(self, observations: Sequence[Observation], seed: int | None = None
                ) -> npt.NDArray[np.float32]:
        """One action sequence per observation (see DiffusionPolicy.predict)."""
        return self._host.query(('predict', self.key, list(observations), seed))

    def sample(self, observations: Sequence[Observation], seeds: Sequence[Sequence[int]]
               ) -> npt.NDArray[np.float32]:
        """K action sequences per observation (see DiffusionPolicy.sample)."""
        rows = [[int(s) for s in row] for row in seeds]
        return self._host.query(('sample', self.key, list(observations), rows))


class PolicyHost:
    """The model process (module docstring); ``threads`` is its torch thread count."""

    def __init__(self, threads: int = 1) -> None:
        self.threads = max(1, threads)
        self._context = multiprocessing.get_context('spawn')
        self._process: SpawnProcess | None = None
        self._serve: Connection | None = None
        self._build: Connection | None = None
        self._serve_lock = threading.Lock()
        self._build_lock = threading.Lock()
        self._start_lock = threading.Lock()
        self._keys = itertools.count(1)
        self._live: dict[int, tuple[bytes, str]] = {}
        """Checkpoint bytes and device of each live model (rebuilt after a restart)."""
        self._released: list[int] = []
        self._closed = False

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the child now (else the first call does)."""
        self._ensure_started()

    def close(self, timeout: float = 5.0) -> None:
        """Stop the child (a running call finishes first)."""
        with self._start_lock:
            self._closed = True
            process, serve, build = self._process, self._serve, self._build
            self._process = self._serve = self._build = None
        for conn in (serve, build):
            if conn is not None:
                conn.close()         # the child's threads see EOF and it exits
        if process is not None:
            process.join(timeout)
            if process.is_alive():
                process.kill()
                process.join(timeout)

    @property
    def pid(self) -> int | None:
        """The child's process id (None before it started)."""
        return None if self._process is None else self._process.pid

    def _ensure_started(self) -> tuple[Connection, Connection]:
        with self._start_lock:
            if self._closed:
                raise ModelHostError('the model host is closed')
            if self._process is not None and self._process.is_alive():
                assert self._serve is not None and self._build is not None
                return self._serve, self._build
            restarted = self._process is not None
            if restarted:
                LOG.error('the model process exited (code %s); starting a new one',
                          self._process.exitcode if self._process else None)
            serve_parent, serve_child = self._context.Pipe()
            build_parent, build_child = self._context.Pipe()
            process = self._context.Process(
                target=_child_main, args=(serve_child, build_child, self.threads),
                name='robopocket-model', daemon=True)
            process.start()
            serve_child.close()
            build_child.close()
            if not build_parent.poll(START_TIMEOUT_S):
                process.kill()
                raise ModelHostError(f'the model process did not start within '
                                     f'{START_TIMEOUT_S:.0f} s')
            try:
                build_parent.recv()                     # its 'ready'
            except EOFError as exc:
                process.join(5.0)                       # for its exit code
                raise ModelHostError(f'the model process exited at start (code '
                                     f'{process.exitcode})') from exc
            self._process, self._serve, self._build = process, serve_parent, build_parent
            if restarted:
                for key, (data, device) in self._live.items():
                    _call(build_parent, ('load', key, data, device, 'eager'))
                    LOG.warning('model %d rebuilt on eager torch in the new model process',
                                key)
            return serve_parent, build_parent

    # -- calls -------------------------------------------------------------------------------
    def load(self, data: bytes, device: str = 'auto', backend: str = 'eager') -> HostedPolicy:
        """Validate and build checkpoint ``data`` in the child (raises CheckpointError or
        PolicyError with the child's reason, like DiffusionPolicy.from_checkpoint)."""
        _, build = self._ensure_started()
        key = next(self._keys)
        with self._build_lock:
            released, self._released = self._released, []
            for old in released:
                self._live.pop(old, None)
                self._call_or_restart(build, ('release', old))
            built: _Built = self._call_or_restart(build, ('load', key, data, device, backend))
            self._live[key] = (data, device)
        return HostedPolicy(self, key, built)

    def release_later(self, key: int) -> None:
        """Free model ``key`` in the child at the next build (safe from a finaliser)."""
        self._released.append(key)

    def query(self, request: tuple[Any, ...]) -> npt.NDArray[np.float32]:
        """Run one predict or sample request in the child."""
        serve, _ = self._ensure_started()
        with self._serve_lock:
            result: npt.NDArray[np.float32] = self._call_or_restart(serve, request)
        return result

    def _call_or_restart(self, conn: Connection, request: tuple[Any, ...]) -> Any:
        try:
            return _call(conn, request)
        except (EOFError, OSError) as exc:
            process = self._process
            if process is not None:
                process.join(5.0)           # a dying child may still be alive for a moment
                if process.is_alive():
                    process.kill()
                    process.join(5.0)
            code = None if process is None else process.exitcode
            self._ensure_started()         # the next call finds a fresh child
            raise ModelHostError(f'the model process died during {request[0]} (exit code '
                                 f'{code}); it was restarted with every live model on eager '
                                 'torch') from exc


def _call(conn: Connection, request: tuple[Any, ...]) -> Any:
    conn.send(request)
    status, *payload = conn.recv()
    if status == 'ok':
        return payload[0]
    kind, message = payload
    raise _ERRORS.get(kind, PolicyError)(message)


# -- the child -------------------------------------------------------------------------------

def _child_main(serve: Connection, build: Connection, threads: int) -> None:
    """The model process: builds on one thread, queries on the main thread."""
    torch.set_num_threads(threads)
    policies: dict[int, Any] = {}
    builder = threading.Thread(target=_build_loop, args=(build, policies), daemon=True)
    builder.start()
    while True:
        try:
            op, key, observations, seeds = serve.recv()
        except EOFError:
            builder.join(5.0)
            policies.clear()    # compiled models free their native threads before exit
            return
        try:
            policy = policies[key]
            if op == 'predict':
                reply: tuple[Any, ...] = ('ok', policy.predict(observations, seed=seeds))
            else:
                reply = ('ok', policy.sample(observations, seeds))
        except KeyError:
            reply = ('error', 'policy', f'model {key} is not loaded in the model process')
        except PolicyError as exc:
            reply = ('error', 'policy', str(exc))
        except Exception as exc:  # torch's RuntimeError and the like: the caller reports it
            reply = ('error', 'runtime', f'{type(exc).__name__}: {exc}')
        serve.send(reply)


def _build_loop(build: Connection, policies: dict[int, Any]) -> None:
    from robopocket_ros.policy.checkpoint import Checkpoint
    from robopocket_ros.policy.policy import DiffusionPolicy

    build.send(('ok', 'ready'))
    while True:
        try:
            op, key, *args = build.recv()
        except EOFError:
            return
        try:
            if op == 'release':
                policies.pop(key, None)
                reply: tuple[Any, ...] = ('ok', None)
            else:
                data, device, backend = args
                policy = DiffusionPolicy.from_checkpoint(Checkpoint.from_bytes(data), device,
                                                         backend)
                policies[key] = policy
                reply = ('ok', _Built(policy.config, policy.version, str(policy.device),
                                      policy.backend))
        except CheckpointError as exc:
            reply = ('error', 'checkpoint', str(exc))
        except PolicyError as exc:
            reply = ('error', 'policy', str(exc))
        except Exception as exc:  # a model that cannot be built: the caller rejects it
            reply = ('error', 'runtime', f'cannot build the model: {type(exc).__name__}: '
                                         f'{exc}')
        build.send(reply)
