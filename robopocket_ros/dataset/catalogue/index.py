"""The episode index (``index.jsonl``): one EpisodeMeta per line, rebuildable from the bags.

The bags in ``episodes/`` are the truth; the index is a cache of their metadata that a
reader trusts only while it lists exactly the episodes on disk. A saved episode is appended
(one line, fsynced) when it sorts last, as it does unless takes overlap; otherwise the file
is rewritten. A line cut short by a crash is ignored (the index then reads as stale), and
so is the whole index while a label edit is pending (``.edit.json``, see
:mod:`~robopocket_ros.dataset.catalogue.labels`). Every write holds the index lock
(``.index.lock``), which edits from other processes take too.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from robopocket_ros.dataset.catalogue.lock import IndexLock
from robopocket_ros.dataset.errors import DamagedFileError, DatasetError
from robopocket_ros.dataset.meta import EpisodeMeta
from robopocket_ros.util.atomic import fsync_path, write_atomic

LOG = logging.getLogger(__name__)

INDEX_NAME = 'index.jsonl'
EDIT_NAME = '.edit.json'
"""A label edit in progress (its intent); the index is stale while it exists."""


BAG_INFO_KEY = 'rosbag2_bagfile_information'
SAFE_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
"""libyaml's safe loader where PyYAML has it (several times faster on a root of bags)."""


def read_bag_info(meta_path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """A bag's ``metadata.yaml``: the whole document and its ``rosbag2_bagfile_information``
    mapping; raises DamagedFileError saying what is wrong with the file."""
    try:
        doc = yaml.load(meta_path.read_text(encoding='utf8'), Loader=SAFE_LOADER)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise DamagedFileError(f'cannot read episode metadata {meta_path}: {exc}') from exc
    info = doc.get(BAG_INFO_KEY) if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise DamagedFileError(f'episode metadata {meta_path} is not rosbag2 metadata: it has '
                               f'no {BAG_INFO_KEY} mapping at its top')
    return doc, info


def read_bag_meta(bag: Path) -> EpisodeMeta:
    """The EpisodeMeta in a finished bag's metadata.yaml ``custom_data``."""
    _, info = read_bag_info(bag / 'metadata.yaml')
    custom = info.get('custom_data') or {}
    if not isinstance(custom, dict):
        raise DamagedFileError(f'episode metadata {bag / "metadata.yaml"}: custom_data is not '
                               'a mapping')
    for rel in info.get('relative_file_paths') or []:
        if not (bag / rel).is_file():
            raise DatasetError(f'bag {bag} lacks its storage file {rel}')
    return EpisodeMeta.from_custom_data(custom)


@dataclass(frozen=True)
class EpisodeRecord:
    """A finished episode: its metadata and its bag directory."""

    meta: EpisodeMeta
    path: Path

    def announcement(self) -> dict[str, Any]:
        """The JSON of a ``/dataset/episodes`` message (docs/topics.md)."""
        data = self.meta.to_dict()
        data['episode'] = self.meta.episode_id
        data['path'] = str(self.path)
        return data


class EpisodeIndex:
    """The index file of a data root and the finished bags it lists.

    Reading is open to anyone; :meth:`ensure`, :meth:`rebuild`, :meth:`add` and
    :meth:`remove` write the file and are for the writer-lock holder only (the data root
    checks that), and for label edits (:mod:`~robopocket_ros.dataset.catalogue.labels`); each write
    holds :attr:`lock`.
    """

    def __init__(self, path: Path, episodes_dir: Path) -> None:
        self.path = path
        self.episodes_dir = episodes_dir
        self.lock = IndexLock(path.parent)
        self.edit_path = path.parent / EDIT_NAME
        self._written: set[str] | None = None
        """The ids in the file as this writer last wrote it (None: not known)."""
        self._last: tuple[int, str] = (0, '')
        self._stamp: tuple[int, int, int] | None = None
        """The file's (inode, size, mtime) after this object's last write: another
        process rewrote it if they differ."""
        self._skipped: set[tuple[Path, str]] = set()
        """The unreadable bags already logged (each is logged once, with its reason)."""

    def episode_dirs(self) -> list[Path]:
        """The finished bags on disk, sorted by name."""
        if not self.episodes_dir.is_dir():
            return []
        return sorted(p for p in self.episodes_dir.iterdir()
                      if p.is_dir() and not p.name.startswith('.'))

    def scan_bags(self) -> list[EpisodeMeta]:
        """Every finished episode's metadata, read from the bags alone, in index order."""
        return self._read_bags(self.episode_dirs())

    def _read_bags(self, bags: Iterable[Path]) -> list[EpisodeMeta]:
        metas = []
        for bag in bags:
            try:
                metas.append(read_bag_meta(bag))
            except DatasetError as exc:
                if (bag, str(exc)) not in self._skipped:
                    self._skipped.add((bag, str(exc)))
                    LOG.error('skipping unreadable episode %s: %s', bag, exc)
        return sorted(metas, key=index_key)

    def _reconciled(self, metas: list[EpisodeMeta]) -> list[EpisodeMeta]:
        """The entries of exactly the bags on disk: ``metas``' for the bags they list, read
        from the bag for the others (a commit between its move and its index line, a
        crash before the line); the cost grows with the difference, not the root."""
        on_disk = {p.name: p for p in self.episode_dirs()}
        kept = [m for m in metas if m.episode_id in on_disk]
        listed = {m.episode_id for m in kept}
        if len(kept) == len(on_disk):
            return kept
        unlisted = [bag for name, bag in sorted(on_disk.items()) if name not in listed]
        LOG.debug('index %s lags %d bag(s): reading them', self.path, len(unlisted))
        return sorted([*kept, *self._read_bags(unlisted)], key=index_key)

    def load(self) -> list[EpisodeMeta]:
        """The index as written, reconciled with the bags on disk (only the bags it does
        not list are read); every bag is read while a label edit is pending or without
        an index file."""
        if self.edit_path.exists():
            LOG.info('a label edit of %s is pending: reading the bags', self.path.parent)
            return self.scan_bags()
        if not self.path.is_file():
            return self.scan_bags()
        return self._reconciled(parse_index(self.path))

    def ensure(self) -> list[EpisodeMeta]:
        """Rewrite the index from the bags if it does not list exactly the episodes on disk
        or cannot be read (the bags are the truth; a damaged index is logged)."""
        with self.lock:
            try:
                current = self._current()
            except DamagedFileError as exc:
                LOG.warning('%s: rewriting it from the bags', str(exc).split('; ')[0])
                current = None
            return self.rebuild() if current is None else current

    def rebuild(self) -> list[EpisodeMeta]:
        """Write the index from the bags alone (atomically) and return it."""
        with self.lock:
            metas = self.scan_bags()
            self._write(metas)
            return metas

    def add(self, meta: EpisodeMeta) -> None:
        """Add a just-committed episode, or replace its entry (a label edit): appended if it
        sorts last in an index this object wrote and no other process rewrote since; else
        the file is rewritten (from the bags only if the index was off)."""
        with self.lock:
            if self._stamp != _file_stamp(self.path):
                self._written = None
            written = self._written
            if written is not None and meta.episode_id not in written and \
                    index_key(meta) > self._last:
                self._written = None                 # until the line is on disk
                with self.path.open('a', encoding='utf8') as file:
                    file.write(_line(meta) + '\n')
                    file.flush()
                fsync_path(self.path)
                written.add(meta.episode_id)
                self._written = written
                self._last = index_key(meta)
                self._stamp = _file_stamp(self.path)
                return
            self._write([*self._others(meta.episode_id), meta])

    def remove(self, episode_id: str) -> None:
        """Rewrite the index without ``episode_id`` (an episode about to leave or gone)."""
        with self.lock:
            self._write(self._others(episode_id))

    def _others(self, episode_id: str) -> list[EpisodeMeta]:
        """The entries of every episode on disk except ``episode_id``: the index file's,
        reconciled with the bags (all of them read while a label edit is pending)."""
        if self.edit_path.exists() or not self.path.is_file():
            return [m for m in self.scan_bags() if m.episode_id != episode_id]
        metas = [m for m in parse_index(self.path) if m.episode_id != episode_id]
        return [m for m in self._reconciled(metas) if m.episode_id != episode_id]

    def _current(self) -> list[EpisodeMeta] | None:
        """The index file's entries if it lists exactly the bags on disk and no edit is
        pending, else None."""
        if not self.path.is_file() or _torn(self.path) or self.edit_path.exists():
            return None
        metas = parse_index(self.path)
        on_disk = {p.name for p in self.episode_dirs()}
        return metas if {m.episode_id for m in metas} == on_disk else None

    def _write(self, metas: Iterable[EpisodeMeta]) -> None:
        ordered = sorted(metas, key=index_key)
        self._written = None
        write_atomic(self.path, ''.join(_line(m) + '\n' for m in ordered))
        self._written = {m.episode_id for m in ordered}
        self._last = index_key(ordered[-1]) if ordered else (0, '')
        self._stamp = _file_stamp(self.path)


def _file_stamp(path: Path) -> tuple[int, int, int] | None:
    """(inode, size, mtime in ns) of a file, None if it does not exist."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        return None
    return info.st_ino, info.st_size, info.st_mtime_ns


def _torn(path: Path) -> bool:
    """Whether the file ends in a line cut short (an append a crash interrupted)."""
    with path.open('rb') as file:
        if file.seek(0, 2) == 0:
            return False
        file.seek(-1, 2)
        return file.read(1) != b'\n'


def _line(meta: EpisodeMeta) -> str:
    return json.dumps(meta.to_dict(), sort_keys=True, separators=(',', ':'))


def index_key(meta: EpisodeMeta) -> tuple[int, str]:
    """The index order: by start time, then id."""
    return meta.start_ns, meta.episode_id


REBUILD_HINT = ('rebuild it from the bags with `robopocket episodes rebuild-index --data-root '
                'DIR` (DataRoot.rebuild_index() in Python)')


def parse_index(path: Path) -> list[EpisodeMeta]:
    """The entries of an index file (a last line cut short by a crash is left out); raises
    DamagedFileError naming a bad line."""
    metas = []
    try:
        text = path.read_text(encoding='utf8')
    except UnicodeDecodeError as exc:
        raise DamagedFileError(f'{path}: not UTF-8 text ({exc.reason} at byte {exc.start}); '
                           f'{REBUILD_HINT}') from exc
    lines = text.splitlines()
    if lines and not text.endswith('\n'):
        lines.pop()
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            metas.append(EpisodeMeta.from_dict(json.loads(line)))
        except (json.JSONDecodeError, DatasetError) as exc:
            raise DamagedFileError(f'{path}:{number}: bad index line ({exc}); '
                               f'{REBUILD_HINT}') from exc
    return metas
