"""What an episode's bytes are: each file of its bag with size and sha256 (the unit of
episode transfer between hosts, docs/deployment.md)."""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.dataset.meta import check_episode_id

HASH_CHUNK = 1 << 20
"""Bytes read at a time while hashing (memory stays flat for bags of any size)."""


@dataclass(frozen=True)
class FileEntry:
    """One file of an episode's bag."""

    name: str
    size: int
    sha256: str


@dataclass(frozen=True)
class Manifest:
    """Every file of one finished episode."""

    episode: str
    files: tuple[FileEntry, ...]

    @property
    def size(self) -> int:
        """Bytes of all files together."""
        return sum(f.size for f in self.files)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {'episode': self.episode,
                'files': [{'name': f.name, 'size': f.size, 'sha256': f.sha256}
                          for f in self.files]}

    @classmethod
    def from_dict(cls, data: Any) -> Manifest:
        """Parse (and check) the JSON form; raises DatasetError."""
        try:
            files = tuple(FileEntry(check_file_name(str(f['name'])), int(f['size']),
                                    str(f['sha256'])) for f in data['files'])
            manifest = cls(check_episode_id(str(data['episode'])), files)
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f'bad episode manifest: {exc!r}') from exc
        for f in files:
            if f.size < 0 or len(f.sha256) != 64:
                raise DatasetError(f'bad episode manifest entry {f}')
        if not files or len({f.name for f in files}) != len(files):
            raise DatasetError(f'episode manifest of {manifest.episode} lists no files or '
                               'one twice')
        return manifest


def check_file_name(name: str) -> str:
    """A bag file name: one path component, no hidden file."""
    if not name or name.startswith('.') or '/' in name or '\\' in name or '\0' in name:
        raise DatasetError(f'{name!r} is not a bag file name')
    return name


def sha256_of(path: Path) -> str:
    """The file's sha256 (hex), read in chunks."""
    digest = hashlib.sha256()
    with path.open('rb') as handle:
        while chunk := handle.read(HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


class ManifestCache:
    """Manifests of finished bags, hashed once per file version (name, size, mtime)."""

    def __init__(self) -> None:
        self._hashes: dict[tuple[str, int, int], str] = {}
        self._lock = threading.Lock()

    def manifest(self, bag: Path) -> Manifest:
        """The manifest of the finished bag directory ``bag``."""
        entries = []
        for path in sorted(bag.iterdir()):
            if not path.is_file() or path.name.startswith('.'):
                continue
            stat = path.stat()
            key = (str(path), stat.st_size, stat.st_mtime_ns)
            with self._lock:
                digest = self._hashes.get(key)
            if digest is None:
                digest = sha256_of(path)
                with self._lock:
                    self._hashes[key] = digest
            entries.append(FileEntry(path.name, stat.st_size, digest))
        return Manifest(check_episode_id(bag.name), tuple(entries))
