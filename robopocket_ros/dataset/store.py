"""The data root on disk: episode bags, the index, crash recovery (docs/dataset.md).

Layout::

    DATA_ROOT/
      episodes/<episode_id>/        finished rosbag2 (MCAP, metadata version 9)
      .incoming/<episode_id>/       bag being recorded
      .incoming/<episode_id>.json   its start metadata (what recovery needs after a crash)
      .recovering/                  scratch space of recovery
      quarantine/<episode_id>/      what recovery could not read, with REASON.txt
      index.jsonl                   one EpisodeMeta per line, rebuildable from the bags
      .writer.lock                  held by the one process that writes this root

Only the lock holder writes; any number of readers may list and read episodes.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

import yaml
from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos

from robopocket_ros.dataset.cdr import (
    TYPESTORE,
    CdrError,
    RawMessage,
    header_stamp_ns,
    verdicts_of_cdr,
)
from robopocket_ros.dataset.meta import DatasetError, EpisodeMeta, check_episode_id
from robopocket_ros.dataset.salvage import salvage_mcap
from robopocket_ros.verdict import EpisodeSummary, Verdict
from robopocket_ros.wire.topics import GRIPPER, TCP_POSE, VALIDITY, device_topic

LOG = logging.getLogger(__name__)

INDEX_NAME = 'index.jsonl'
RECOVERED_REASON = 'recovered after the writer stopped mid-episode'


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a reader sees the old or the new file, never half."""
    tmp = path.with_name(f'.{path.name}.tmp')
    with tmp.open('w', encoding='utf8') as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def read_bag_meta(bag: Path) -> EpisodeMeta:
    """The EpisodeMeta in a finished bag's metadata.yaml ``custom_data``."""
    meta_path = bag / 'metadata.yaml'
    try:
        doc = yaml.safe_load(meta_path.read_text(encoding='utf8'))
        info = doc['rosbag2_bagfile_information']
        custom = info.get('custom_data') or {}
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise DatasetError(f'cannot read episode metadata {meta_path}: {exc}') from exc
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


@dataclass
class RecoveryReport:
    """What start-up recovery found in ``.incoming/``."""

    recovered: list[EpisodeRecord] = field(default_factory=list)
    quarantined: list[tuple[str, Path, str]] = field(default_factory=list)
    """``(episode_id, quarantine path, reason)`` of each bag that could not be read."""

    @property
    def clean(self) -> bool:
        """True when nothing was left over."""
        return not self.recovered and not self.quarantined


class DataRoot:
    """One dataset directory: list and filter episodes; record them when holding the lock."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root).expanduser()
        self.episodes_dir = self.root / 'episodes'
        self.incoming = self.root / '.incoming'
        self.recovering = self.root / '.recovering'
        self.quarantine = self.root / 'quarantine'
        self.index_path = self.root / INDEX_NAME
        self._lock: IO[bytes] | None = None

    # -- reading ------------------------------------------------------------------------------

    def load_index(self) -> list[EpisodeMeta]:
        """The index as written; rebuilt in memory from the bags if it is missing or stale."""
        if self.index_path.is_file():
            metas = _parse_index(self.index_path)
            on_disk = {p.name for p in self._episode_dirs()}
            if {m.episode_id for m in metas} == on_disk:
                return metas
            LOG.warning('index %s does not match %s: reading the bags', self.index_path,
                        self.episodes_dir)
        return self.scan_bags()

    def scan_bags(self) -> list[EpisodeMeta]:
        """Every finished episode's metadata, read from the bags alone, in index order."""
        metas = []
        for bag in self._episode_dirs():
            try:
                metas.append(read_bag_meta(bag))
            except DatasetError as exc:
                LOG.error('skipping unreadable episode %s: %s', bag, exc)
        return sorted(metas, key=_index_key)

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
    ) -> list[EpisodeRecord]:
        """Finished episodes matching every filter given (``device`` matches any device of
        a rig episode; ``since_ns``/``until_ns`` bound the start stamp), oldest first."""
        out = []
        for meta in self.load_index():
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
            raise DatasetError(f'no episode {episode_id!r} in {self.episodes_dir}')
        return EpisodeRecord(read_bag_meta(bag), bag)

    def _episode_dirs(self) -> list[Path]:
        if not self.episodes_dir.is_dir():
            return []
        return sorted(p for p in self.episodes_dir.iterdir()
                      if p.is_dir() and not p.name.startswith('.'))

    # -- writing ------------------------------------------------------------------------------

    def acquire(self) -> RecoveryReport:
        """Take the writer lock (one writer per root), create the layout and recover.

        Raises DatasetError if another process holds the lock.
        """
        for path in (self.root, self.episodes_dir, self.incoming, self.quarantine):
            path.mkdir(parents=True, exist_ok=True)
        handle = (self.root / '.writer.lock').open('ab')
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise DatasetError(
                f'{self.root} is being written by another process (it holds '
                f'{self.root / ".writer.lock"}); run one dataset_writer per data root'
            ) from None
        self._lock = handle
        report = self.recover()
        self.ensure_index()
        return report

    def release(self) -> None:
        """Give the writer lock back."""
        if self._lock is not None:
            fcntl.flock(self._lock.fileno(), fcntl.LOCK_UN)
            self._lock.close()
            self._lock = None

    def _require_lock(self) -> None:
        if self._lock is None:
            raise DatasetError(f'{self.root}: call acquire() before writing episodes')

    def ensure_index(self) -> list[EpisodeMeta]:
        """Rewrite the index from the bags if it does not list exactly the episodes on disk."""
        self._require_lock()
        on_disk = {p.name for p in self._episode_dirs()}
        if self.index_path.is_file():
            metas = _parse_index(self.index_path)
            if {m.episode_id for m in metas} == on_disk:
                return metas
        return self.rebuild_index()

    def rebuild_index(self) -> list[EpisodeMeta]:
        """Write the index from the bags alone (atomically) and return it."""
        self._require_lock()
        metas = self.scan_bags()
        self._write_index(metas)
        return metas

    def _write_index(self, metas: Iterable[EpisodeMeta]) -> None:
        lines = [json.dumps(m.to_dict(), sort_keys=True, separators=(',', ':'))
                 for m in sorted(metas, key=_index_key)]
        write_atomic(self.index_path, ''.join(line + '\n' for line in lines))

    def _add_to_index(self, meta: EpisodeMeta) -> None:
        """Append a just-committed episode; rebuild from the bags only if the index was off."""
        on_disk = {p.name for p in self._episode_dirs()}
        metas = _parse_index(self.index_path) if self.index_path.is_file() else []
        metas = [m for m in metas if m.episode_id != meta.episode_id]
        if {m.episode_id for m in metas} | {meta.episode_id} != on_disk:
            metas = [m for m in self.rebuild_index() if m.episode_id != meta.episode_id]
        self._write_index([*metas, meta])

    def begin(self, meta: EpisodeMeta) -> EpisodeWriter:
        """Start recording an episode under ``.incoming/``."""
        self._require_lock()
        return EpisodeWriter(self, meta)

    def commit(self, bag: Path, meta: EpisodeMeta) -> EpisodeRecord:
        """Move a closed bag into ``episodes/`` (fsync, atomic rename) and index it."""
        target = self.episodes_dir / meta.episode_id
        if target.exists():
            raise DatasetError(f'episode {meta.episode_id} already exists at {target}')
        for item in bag.iterdir():
            _fsync_file(item)
        _fsync_dir(bag)
        os.rename(bag, target)
        _fsync_dir(bag.parent)
        _fsync_dir(self.episodes_dir)
        self._add_to_index(meta)
        return EpisodeRecord(meta, target)

    # -- recovery -----------------------------------------------------------------------------

    def recover(self) -> RecoveryReport:
        """Finalise (as ``incomplete``) or quarantine everything a crash left in ``.incoming/``."""
        self._require_lock()
        report = RecoveryReport()
        if self.recovering.exists():
            shutil.rmtree(self.recovering)
        if not self.incoming.is_dir():
            return report
        ids = sorted({p.name[:-5] if p.name.endswith('.json') else p.name
                      for p in self.incoming.iterdir() if not p.name.startswith('.')})
        for episode_id in ids:
            bag = self.incoming / episode_id
            sidecar = self.incoming / f'{episode_id}.json'
            try:
                record = self._recover_one(episode_id, bag, sidecar)
            except (DatasetError, OSError, CdrError) as exc:
                where = self._quarantine(episode_id, bag, sidecar, str(exc))
                LOG.error('episode %s could not be recovered (%s): moved to %s',
                          episode_id, exc, where)
                report.quarantined.append((episode_id, where, str(exc)))
                continue
            if record is not None:
                LOG.warning('recovered episode %s (%d frames) as %s', episode_id,
                            record.meta.frames, record.meta.status)
                report.recovered.append(record)
        return report

    def _recover_one(self, episode_id: str, bag: Path, sidecar: Path) -> EpisodeRecord | None:
        if (self.episodes_dir / episode_id).is_dir():
            # Committed (or recovered) already; only the leftovers of cleaning up remain.
            shutil.rmtree(bag, ignore_errors=True)
            sidecar.unlink(missing_ok=True)
            return None
        if (bag / 'metadata.yaml').is_file():
            # Closed but not yet moved: the bag is whole.
            meta = read_bag_meta(bag)
            sidecar.unlink(missing_ok=True)
            return self.commit(bag, meta)
        if not sidecar.is_file():
            if not bag.exists():
                return None
            raise DatasetError('bag without start metadata (.json sidecar)')
        try:
            start = EpisodeMeta.from_dict(json.loads(sidecar.read_text(encoding='utf8')))
        except (json.JSONDecodeError, DatasetError) as exc:
            raise DatasetError(f'unreadable start metadata {sidecar.name}: {exc}') from exc
        mcap = bag / f'{episode_id}.mcap'
        if not mcap.is_file():
            if bag.exists():
                raise DatasetError(f'{bag} has no {mcap.name}')
            sidecar.unlink()  # crashed before the bag was opened: nothing was recorded
            return None
        salvage = salvage_mcap(mcap)
        if not salvage.messages:
            raise DatasetError(f'no readable message in {mcap.name} ({salvage.stopped_at})')
        self.recovering.mkdir(exist_ok=True)
        writer = EpisodeWriter(self, start, scratch=self.recovering)
        try:
            for cid, log_time, data in sorted(salvage.messages, key=lambda m: m[1]):
                channel = salvage.channels[cid]
                qos = parse_qos(channel.metadata.get('offered_qos_profiles', ''))
                writer.write(channel.topic, channel.msgtype, data, log_time, qos)
            stop_ns = max(m[1] for m in salvage.messages)
            meta = writer.close(status='incomplete', stop_ns=stop_ns, reason=RECOVERED_REASON)
        except BaseException:
            writer.abort()
            raise
        record = self.commit(writer.path, meta)
        shutil.rmtree(bag)
        sidecar.unlink()
        _fsync_dir(self.incoming)
        return record

    def _quarantine(self, episode_id: str, bag: Path, sidecar: Path, reason: str) -> Path:
        base = self.quarantine / episode_id
        target, n = base, 1
        while target.exists():
            target, n = base.with_name(f'{episode_id}.{n}'), n + 1
        target.mkdir(parents=True)
        if bag.exists():
            os.rename(bag, target / 'bag')
        if sidecar.exists():
            os.rename(sidecar, target / 'start.json')
        (target / 'REASON.txt').write_text(reason + '\n', encoding='utf8')
        _fsync_dir(target)
        _fsync_dir(self.incoming)
        return target


class EpisodeWriter:
    """One episode being recorded: raw CDR messages into an MCAP rosbag2 under ``.incoming/``.

    Not thread-safe: one thread (the dataset writer's disk thread) owns it. Connections are
    created on a topic's first message with the publisher QoS profiles given then.
    """

    def __init__(self, root: DataRoot, meta: EpisodeMeta, scratch: Path | None = None) -> None:
        self.meta = meta
        self._root = root
        self.path = (scratch or root.incoming) / meta.episode_id
        self._sidecar = None if scratch else root.incoming / f'{meta.episode_id}.json'
        if self.path.exists() or (root.episodes_dir / meta.episode_id).exists():
            raise DatasetError(f'episode {meta.episode_id} exists already')
        if self._sidecar is not None:
            write_atomic(self._sidecar, json.dumps(meta.to_dict()))
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Connection] = {}
        self._frame_topics = {device_topic(d, TCP_POSE) for d in meta.devices}
        self._validity_topics = {device_topic(d, VALIDITY) for d in meta.devices}
        self._track_topics = self._frame_topics | self._validity_topics | {
            device_topic(d, GRIPPER) for d in meta.devices}
        self.track: list[RawMessage] = []
        """The pose, gripper and validity messages written (small): the replay trajectory
        is built from them without reading the bag back."""
        self._frame_stamps: set[int] = set()
        self._verdicts: dict[tuple[str, int], Verdict] = {}
        self.messages = 0
        self.frames = 0
        self.bad_messages = 0
        self.last_ns = meta.start_ns

    def write(self, topic: str, msgtype: str, data: bytes | memoryview, stamp_ns: int,
              qos: Sequence[Qos] = ()) -> None:
        """Append one message (CDR bytes as received) logged at ``stamp_ns``."""
        conn = self._connections.get(topic)
        if conn is None:
            if msgtype not in TYPESTORE.fielddefs:
                raise DatasetError(f'{topic}: message type {msgtype!r} is not a standard type')
            conn = self._writer.add_connection(topic, msgtype, typestore=TYPESTORE,
                                               offered_qos_profiles=list(qos))
            self._connections[topic] = conn
        elif conn.msgtype != msgtype:
            raise DatasetError(f'{topic} changed type from {conn.msgtype} to {msgtype}')
        self._writer.write(conn, stamp_ns, data)
        self.messages += 1
        self.last_ns = max(self.last_ns, stamp_ns)
        if topic in self._track_topics:
            self.track.append(RawMessage(topic, msgtype, stamp_ns, bytes(data)))
        try:
            if topic in self._frame_topics:
                self.frames += 1
                self._frame_stamps.add(header_stamp_ns(data))
            elif topic in self._validity_topics:
                for verdict in verdicts_of_cdr(data):
                    self._verdicts[(verdict.device, verdict.stamp_ns)] = verdict
        except CdrError as exc:
            self.bad_messages += 1
            LOG.warning('%s: %s (kept in the bag, not counted)', topic, exc)

    def flush(self, sync: bool = True) -> None:
        """Put everything written so far on disk, so that a crash loses nothing before it.

        rosbags keeps up to 1 MiB of messages in an open chunk; this closes the chunk early
        (a complete chunk is what recovery can read) and flushes (and fsyncs) the file.
        """
        storage = self._writer.storage
        if storage is None:
            return
        # rosbags 0.11.9 McapWriter internals (pinned in requirements.txt).
        if storage.chunk.bio.tell():  # type: ignore[attr-defined]
            storage.close_chunk()  # type: ignore[attr-defined]
        storage.bio.flush()  # type: ignore[attr-defined]
        if sync:
            os.fsync(storage.bio.fileno())  # type: ignore[attr-defined]

    def summary(self) -> EpisodeSummary:
        """Verdicts of the recorded frames so far (validity of other frames is ignored)."""
        return EpisodeSummary.of(v for (_, stamp), v in sorted(self._verdicts.items())
                                 if stamp in self._frame_stamps)

    def close(self, status: str, stop_ns: int, reason: str = '') -> EpisodeMeta:
        """Write the metadata and close the bag (it stays where it is: see DataRoot.commit)."""
        summary = self.summary()
        meta = replace(
            self.meta, status=status, stop_ns=stop_ns, reason=reason, frames=self.frames,
            checked_frames=summary.frames, invalid_frames=summary.invalid_frames,
            invalid_reasons=dict(summary.reasons), message_count=self.messages,
        )
        for key, value in meta.to_custom_data().items():
            self._writer.set_custom_data(key, value)
        self._writer.close()
        self.meta = meta
        return meta

    def finish(self, status: str, stop_ns: int, reason: str = '') -> EpisodeRecord:
        """Close, move into ``episodes/`` atomically and index: the episode is published."""
        meta = self.close(status, stop_ns, reason)
        record = self._root.commit(self.path, meta)
        if self._sidecar is not None:
            self._sidecar.unlink()
            _fsync_dir(self._sidecar.parent)
        return record

    def abort(self) -> None:
        """Drop everything recorded (a discarded take): nothing is left on disk."""
        self._writer.abort()
        shutil.rmtree(self.path, ignore_errors=True)
        if self._sidecar is not None:
            self._sidecar.unlink(missing_ok=True)
            _fsync_dir(self._sidecar.parent)


def _index_key(meta: EpisodeMeta) -> tuple[int, str]:
    return meta.start_ns, meta.episode_id


def _parse_index(path: Path) -> list[EpisodeMeta]:
    metas = []
    for number, line in enumerate(path.read_text(encoding='utf8').splitlines(), 1):
        if not line.strip():
            continue
        try:
            metas.append(EpisodeMeta.from_dict(json.loads(line)))
        except (json.JSONDecodeError, DatasetError) as exc:
            raise DatasetError(f'{path}:{number}: bad index line ({exc}); '
                               'rebuild it with DataRoot.rebuild_index()') from exc
    return metas
