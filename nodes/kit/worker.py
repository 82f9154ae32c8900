"""A node's background thread, the one way the nodes run work off the executor.

``body(stopping)`` runs on its own daemon thread from :meth:`NodeWorker.start` until it
returns; :meth:`NodeWorker.stop` sets ``stopping``, calls ``wake`` (what unblocks a body
waiting on its own queue or condition) and joins, with a deadline. An exception ending the
body is logged, never raised into the executor; a body that outlives the deadline is named
in an error line.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from rclpy.impl.rcutils_logger import RcutilsLogger

Body = Callable[[threading.Event], None]


class NodeWorker:
    """One background thread of a node, started and stopped with it."""

    def __init__(self, logger: RcutilsLogger, name: str, body: Body,
                 wake: Callable[[], None] | None = None) -> None:
        self.name = name
        self.stopping = threading.Event()
        """Set by :meth:`stop`: the body should return."""
        self._logger = logger
        self._body = body
        self._wake = wake
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _run(self) -> None:
        try:
            self._body(self.stopping)
        except Exception as exc:  # the node stays up and says why its worker ended
            self._logger.error(f'{self.name} stopped: {type(exc).__name__}: {exc}')

    @property
    def native_id(self) -> int | None:
        """The thread's OS id (None before it started)."""
        return self._thread.native_id

    def start(self) -> NodeWorker:
        """Start the thread; returns self."""
        self._thread.start()
        return self

    def stop(self, timeout_s: float) -> bool:
        """Ask the body to return and wait up to ``timeout_s``; whether it did."""
        self.stopping.set()
        if self._wake is not None:
            self._wake()
        self._thread.join(timeout=timeout_s)
        if self._thread.is_alive():
            self._logger.error(f'{self.name} did not stop within {timeout_s:g} s')
            return False
        return True
