"""One writer per data root: an exclusive ``flock`` on ``.writer.lock``; and the index lock.

The kernel drops a lock when its holder dies, so a crashed writer never blocks the next.
"""

from __future__ import annotations

import fcntl
import threading
from pathlib import Path
from typing import IO

from robopocket_ros.dataset.errors import DatasetError

LOCK_NAME = '.writer.lock'


class WriterLock:
    """The writer lock of the data root ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.path = root / LOCK_NAME
        self._handle: IO[bytes] | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._handle is not None

    def acquire(self) -> None:
        """Take the lock; raises DatasetError if another process holds it."""
        handle = self.path.open('ab')
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise DatasetError(
                f'{self.root} is being written by another process (it holds {self.path}); '
                'run one dataset_writer per data root'
            ) from None
        self._handle = handle

    def release(self) -> None:
        """Give the lock back (nothing happens if it is not held)."""
        if self._handle is not None:
            fcntl.flock(self._handle.fileno(), fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None

    def require(self) -> None:
        """Raise DatasetError unless the lock is held."""
        if self._handle is None:
            raise DatasetError(f'{self.root}: call acquire() before writing episodes')


INDEX_LOCK_NAME = '.index.lock'


class IndexLock:
    """A short-lived exclusive ``flock`` on ``.index.lock``, taken around every write of the
    index (by the writer) and around every label edit (by any process): a context manager
    that blocks until the lock is free. Re-entrant within one object (its thread)."""

    def __init__(self, root: Path) -> None:
        self.path = root / INDEX_LOCK_NAME
        self._mutex = threading.RLock()
        self._depth = 0
        self._handle: IO[bytes] | None = None

    def __enter__(self) -> IndexLock:
        self._mutex.acquire()
        if self._depth == 0:
            handle = self.path.open('ab')
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
            self._handle = handle
        self._depth += 1
        return self

    def __exit__(self, *exc: object) -> None:
        self._depth -= 1
        if self._depth == 0 and self._handle is not None:
            fcntl.flock(self._handle.fileno(), fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None
        self._mutex.release()
