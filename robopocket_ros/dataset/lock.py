"""One writer per data root: an exclusive ``flock`` on ``.writer.lock``.

The kernel drops the lock when its holder dies, so a crashed writer never blocks the next.
"""

from __future__ import annotations

import fcntl
from pathlib import Path
from typing import IO

from robopocket_ros.dataset.meta import DatasetError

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
