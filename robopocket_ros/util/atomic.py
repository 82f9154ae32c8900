"""Durable file updates: a reader, or the process after a crash, sees the old file or the new
one, never half of one."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def fsync_path(path: Path | str) -> None:
    """Flush a file's (or a directory's entries') data to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path | str, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` atomically and durably; returns the path.

    The data goes to a hidden temporary file in the same directory, is fsynced and renamed
    over ``path``; then the directory is fsynced so that the rename survives a power cut.
    """
    target = Path(path)
    payload = data.encode('utf8') if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f'.{target.name}.', suffix='.tmp', dir=target.parent)
    try:
        with os.fdopen(fd, 'wb') as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_path(target.parent)
    return target


def remove_partial_writes(path: Path | str) -> list[Path]:
    """Delete the temporary files a process killed inside :func:`write_atomic` of ``path``
    left next to it (the target itself is whole: the old or the new file); returns them.
    Call it only while no process writes ``path``."""
    target = Path(path)
    stale = sorted(target.parent.glob(f'.{target.name}.*.tmp'))
    for leftover in stale:
        leftover.unlink(missing_ok=True)
    return stale
