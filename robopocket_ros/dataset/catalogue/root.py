"""The data root on disk as a catalogue: its layout, its finished episodes, the index, the
writer lock and the commit of a closed bag (docs/dataset.md).

:class:`Catalogue` is what reading, serving and label edits need;
:class:`~robopocket_ros.dataset.recording.root.DataRoot` adds recording (the lock taken,
crash recovery, episode writers) and is the one entry point callers use. The jobs live in
their modules: the index (:mod:`~robopocket_ros.dataset.catalogue.index`), the writer lock
(:mod:`~robopocket_ros.dataset.catalogue.lock`), labels, delete and restore
(:mod:`~robopocket_ros.dataset.catalogue.labels`).

Layout::

    DATA_ROOT/
      episodes/<episode_id>/        finished rosbag2 (MCAP, metadata version 9)
      .incoming/<episode_id>/       bag being recorded
      .incoming/<episode_id>.json   its start metadata (what recovery needs after a crash)
      .recovering/                  scratch space of recovery
      quarantine/<episode_id>/      what recovery could not read, with REASON.txt
      trash/<episode_id>/           deleted episodes (restorable)
      index.jsonl                   one EpisodeMeta per line, rebuildable from the bags
      .writer.lock                  held by the one process that writes this root
      .index.lock                   held briefly around every index write and label edit
      .edit.json                    a label edit in progress (finished by the next edit)
      root_id                       this root's identity (a uuid, made by the first writer)
      .mirror/<episode_id>/         an episode being copied from another host's root

Only the lock holder records; label edits may run beside it (they take the index lock);
any number of readers may list and read episodes.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from robopocket_ros.dataset.catalogue.index import (
    INDEX_NAME,
    EpisodeIndex,
    EpisodeRecord,
    read_bag_meta,
)
from robopocket_ros.dataset.catalogue.lock import WriterLock
from robopocket_ros.dataset.errors import DatasetError, UnknownEpisodeError
from robopocket_ros.dataset.meta import EpisodeMeta, check_episode_id
from robopocket_ros.util.atomic import fsync_path

__all__ = ['Catalogue', 'EpisodeRecord', 'commit_bag', 'read_bag_meta']

ROOT_ID_NAME = 'root_id'
NO_OUTCOME = 'none'
"""The ``outcome`` filter that matches episodes without an outcome."""


def commit_bag(bag: Path, target: Path) -> None:
    """Move a closed bag to ``target`` durably: fsync its files, rename, fsync both parents."""
    if target.exists():
        raise DatasetError(f'episode {target.name} already exists at {target}')
    for item in bag.iterdir():
        fsync_path(item)
    fsync_path(bag)
    os.rename(bag, target)
    fsync_path(bag.parent)
    fsync_path(target.parent)


class Catalogue:
    """One dataset directory: list and filter episodes; with the writer lock held, keep the
    index and commit closed bags."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root).expanduser()
        self.episodes_dir = self.root / 'episodes'
        self.incoming = self.root / '.incoming'
        self.recovering = self.root / '.recovering'
        self.quarantine = self.root / 'quarantine'
        self.trash_dir = self.root / 'trash'
        self.mirror_dir = self.root / '.mirror'
        self.index_path = self.root / INDEX_NAME
        self._index = EpisodeIndex(self.index_path, self.episodes_dir)
        self._lock = WriterLock(self.root)

    # -- reading ------------------------------------------------------------------------------

    def root_id(self) -> str:
        """This root's identity ('' before its first writer made one): two processes whose
        roots have the same id share one disk."""
        try:
            return (self.root / ROOT_ID_NAME).read_text(encoding='utf8').strip()
        except (FileNotFoundError, NotADirectoryError):
            return ''

    @property
    def index(self) -> EpisodeIndex:
        """The index of this root (label edits write it under its lock)."""
        return self._index

    def load_index(self) -> list[EpisodeMeta]:
        """The index as written; rebuilt in memory from the bags if it is missing or stale."""
        return self._index.load()

    def scan_bags(self) -> list[EpisodeMeta]:
        """Every finished episode's metadata, read from the bags alone, in index order."""
        return self._index.scan_bags()

    def episodes(
        self,
        *,
        kind: str | None = None,
        task: str | None = None,
        device: str | None = None,
        user: str | None = None,
        status: str | None = None,
        since_ns: int | None = None,
        until_ns: int | None = None,
        outcome: str | None = None,
        tags: Iterable[str] = (),
    ) -> list[EpisodeRecord]:
        """Finished episodes matching every filter given (``device`` matches any device of
        a rig episode; ``since_ns``/``until_ns`` bound the start stamp; ``outcome``
        ``'none'`` matches episodes without one; an episode must carry all ``tags``),
        oldest first."""
        wanted = set(tags)
        out = []
        for meta in self.load_index():
            if outcome is not None and (meta.outcome or NO_OUTCOME) != outcome:
                continue
            if not wanted <= set(meta.tags):
                continue
            if kind is not None and meta.kind != kind:
                continue
            if task is not None and meta.task != task:
                continue
            if device is not None and device not in meta.devices:
                continue
            if user is not None and meta.user != user:
                continue
            if status is not None and meta.status != status:
                continue
            if since_ns is not None and meta.start_ns < since_ns:
                continue
            if until_ns is not None and meta.start_ns >= until_ns:
                continue
            out.append(EpisodeRecord(meta, self.episodes_dir / meta.episode_id))
        return out

    def episode(self, episode_id: str) -> EpisodeRecord:
        """One finished episode by id."""
        bag = self.episodes_dir / check_episode_id(episode_id)
        if not bag.is_dir():
            raise UnknownEpisodeError(f'no episode {episode_id!r} in {self.episodes_dir}')
        return EpisodeRecord(read_bag_meta(bag), bag)

    # -- writing ------------------------------------------------------------------------------

    def release(self) -> None:
        """Give the writer lock back."""
        self._lock.release()

    def ensure_index(self) -> list[EpisodeMeta]:
        """Rewrite the index from the bags if it does not list exactly the episodes on disk."""
        self._lock.require()
        return self._index.ensure()

    def rebuild_index(self) -> list[EpisodeMeta]:
        """Write the index from the bags alone (atomically) and return it."""
        self._lock.require()
        return self._index.rebuild()

    def commit(self, bag: Path, meta: EpisodeMeta) -> EpisodeRecord:
        """Move a closed bag into ``episodes/`` (fsync, atomic rename) and index it."""
        target = self.episodes_dir / meta.episode_id
        commit_bag(bag, target)
        self._index.add(meta)
        return EpisodeRecord(meta, target)
