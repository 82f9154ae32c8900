"""Test harness: loopback-only DDS, a fresh rclpy Context per test, spin-until helpers."""

from __future__ import annotations

import fcntl
import os
import random
import socket
import tempfile
import threading
import time
import weakref
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='robopocket-roslog-'))

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node

from robopocket_ros.nodes.kit.logs import core_logs_to


def pytest_report_header() -> str | None:
    """One line when the web phone's browser tests cannot run here."""
    from web_browser import CHROMIUM

    if CHROMIUM is not None:
        return None
    return ('browser tests (test_web_phone.py) skipped: chromium not found; install it '
            'with `apt-get install chromium`')


def _domain_ids() -> Iterator[int]:
    """Domain ids 1..229 in a random order per run, each used once before any repeats: a
    test never lands in the domain the previous ones used, and concurrent runs on this
    machine are unlikely to meet. Under pytest-xdist each worker draws from its own share
    (ids ≡ worker index mod worker count), so two tests running at once never share one."""
    worker = os.environ.get('PYTEST_XDIST_WORKER', 'gw0')
    count = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
    index = int(worker.removeprefix('gw'))
    ids = [i for i in range(1, 230) if i % count == index % count]
    while True:
        random.SystemRandom().shuffle(ids)
        yield from ids


_DOMAIN_IDS = _domain_ids()


def draw_domain_id() -> int:
    """A DDS domain no other test of this run uses at the same time (module fixtures)."""
    return next(_DOMAIN_IDS)


@pytest.fixture(scope='module')
def whole_system_alone(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Hold this run's lock for whole-system tests (the demos, the study) for a module:
    each runs every node in real time on two cores, so no two of them run at once under
    pytest-xdist (the other worker goes on with lighter tests)."""
    lock = tmp_path_factory.getbasetemp().parent / 'robopocket-whole-system.lock'
    with open(lock, 'a') as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@pytest.fixture
def domain_id() -> int:
    """The DDS domain of this test (also exported to subprocesses via ``ros_env``)."""
    return draw_domain_id()


@pytest.fixture
def ros_context(domain_id: int, monkeypatch: pytest.MonkeyPatch) -> Iterator[Context]:
    """A fresh, initialised rclpy Context in its own domain; shut down after the test.

    Every node the test leaves alive is destroyed first: a node outlives its context's
    shutdown and keeps its DDS participant (and transient-local samples) on the wire, where
    a later test that draws the same domain would hear it."""
    alive: weakref.WeakSet[Node] = weakref.WeakSet()
    node_init, node_destroy = Node.__init__, Node.destroy_node

    def init(self: Node, *args: object, **kwargs: object) -> None:
        node_init(self, *args, **kwargs)  # type: ignore[arg-type]
        alive.add(self)

    def destroy(self: Node) -> None:
        alive.discard(self)
        node_destroy(self)

    monkeypatch.setattr(Node, '__init__', init)
    monkeypatch.setattr(Node, 'destroy_node', destroy)
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        yield context
    finally:
        for node in list(alive):
            node.destroy_node()
        context.try_shutdown()
        context.destroy()


@pytest.fixture
def executor(ros_context: Context) -> Iterator[SingleThreadedExecutor]:
    """A SingleThreadedExecutor on the test's context."""
    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        ex.shutdown()


def _loopback_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


@pytest.fixture
def ros_env(domain_id: int) -> dict[str, str]:
    """Environment for subprocesses that must join this test's DDS domain, on loopback."""
    return _loopback_env(domain_id)


@pytest.fixture(scope='module')
def ros_env_module() -> dict[str, str]:
    """``ros_env`` for a whole module (one whole-system run serves every test of it), on a
    domain of its own."""
    return _loopback_env(draw_domain_id())


def spin_until(
    executor: Executor,
    predicate: Callable[[], bool],
    timeout: float = 10.0,
    what: str = 'condition',
) -> None:
    """Spin ``executor`` until ``predicate()`` holds; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f'timed out after {timeout:.1f} s waiting for {what}')
        executor.spin_once(timeout_sec=0.02)


def wait_until(
    predicate: Callable[[], bool], timeout: float = 10.0, what: str = 'condition'
) -> None:
    """Poll ``predicate()`` (no executor) until it holds; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f'timed out after {timeout:.1f} s waiting for {what}')
        time.sleep(0.01)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


@contextmanager
def spinning(executor: Executor, *nodes: Node) -> Iterator[None]:
    """Spin ``executor`` (with ``nodes`` added) in a background thread for the block; the
    core's logging goes to the nodes' ROS loggers meanwhile, as under ``run_node``."""
    logs = ExitStack()
    for node in nodes:
        executor.add_node(node)
        logs.enter_context(core_logs_to(node))
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        with logs:
            yield
    finally:
        stop.set()
        thread.join(5)
