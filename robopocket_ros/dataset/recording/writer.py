"""Recording one episode: raw CDR messages into an MCAP rosbag2, then the atomic commit.

A bag is recorded under ``.incoming/`` (with a ``.json`` sidecar holding its start metadata,
which recovery needs after a crash), closed there, and published by the catalogue's
``commit_bag``: every file fsynced, then one rename into ``episodes/``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer

from robopocket_ros.dataset.catalogue.index import EpisodeRecord
from robopocket_ros.dataset.catalogue.root import Catalogue
from robopocket_ros.dataset.cdr import TYPESTORE, RawMessage, header_stamp_ns, verdicts_of_cdr
from robopocket_ros.dataset.errors import CdrError, DatasetError
from robopocket_ros.dataset.meta import EpisodeMeta
from robopocket_ros.dataset.recording.tf import DERIVED_TOPICS, TF_TYPE, EpisodeTf
from robopocket_ros.domain.verdict import EpisodeSummary, Verdict
from robopocket_ros.util.atomic import fsync_path, write_atomic
from robopocket_ros.wire.topics import (
    GRIPPER,
    RIG_RIGHT_IN_LEFT,
    TCP_POSE,
    VALIDITY,
    device_topic,
    split_rig_topic,
)

LOG = logging.getLogger(__name__)


class EpisodeWriter:
    """One episode being recorded: raw CDR messages into an MCAP rosbag2 under ``.incoming/``.

    Not thread-safe: one thread (the dataset writer's disk thread) owns it. Connections are
    created on a topic's first message with the publisher QoS profiles given then. ``/tf``
    and ``/tf_static`` are derived from the messages written
    (:mod:`~robopocket_ros.dataset.recording.tf`) and not counted in ``messages``.
    """

    def __init__(self, root: Catalogue, meta: EpisodeMeta, scratch: Path | None = None) -> None:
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
        self._tf = EpisodeTf(meta.devices, meta.rig)
        self._frame_topics = {device_topic(d, TCP_POSE) for d in meta.devices}
        self._validity_topics = {device_topic(d, VALIDITY) for d in meta.devices}
        self._track_topics = self._frame_topics | self._validity_topics | {
            device_topic(d, GRIPPER) for d in meta.devices}
        self._alignment = (meta.rig, RIG_RIGHT_IN_LEFT) if len(meta.devices) == 2 else None
        self.alignments = 0
        """The rig's ``right_world_in_left`` messages written (a rig take's only)."""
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
        """Append one message (CDR bytes as received) logged at ``stamp_ns``, and the TF
        message it implies at the same log time."""
        if topic in DERIVED_TOPICS:
            raise DatasetError(f'{topic} is derived by the episode writer, not recorded')
        self._writer.write(self._connection(topic, msgtype, qos), stamp_ns, data)
        self.messages += 1
        self.last_ns = max(self.last_ns, stamp_ns)
        if topic in self._track_topics:
            self.track.append(RawMessage(topic, msgtype, stamp_ns, bytes(data)))
        elif self._alignment is not None and split_rig_topic(topic) == self._alignment:
            self.alignments += 1
        derived = None
        try:
            if topic in self._frame_topics:
                self.frames += 1
                self._frame_stamps.add(header_stamp_ns(data))
            elif topic in self._validity_topics:
                for verdict in verdicts_of_cdr(data):
                    self._verdicts[(verdict.device, verdict.stamp_ns)] = verdict
            derived = self._tf.derive(topic, msgtype, data)
        except CdrError as exc:
            self.bad_messages += 1
            LOG.warning('%s: %s (kept in the bag, not counted)', topic, exc)
        if derived is not None:
            self._writer.write(self._connection(derived.topic, TF_TYPE, (derived.qos,)),
                               stamp_ns, derived.data)

    def _connection(self, topic: str, msgtype: str, qos: Sequence[Qos]) -> Connection:
        """The topic's connection, created on its first message."""
        conn = self._connections.get(topic)
        if conn is None:
            if msgtype not in TYPESTORE.fielddefs:
                raise DatasetError(f'{topic}: message type {msgtype!r} is not a standard type')
            conn = self._writer.add_connection(topic, msgtype, typestore=TYPESTORE,
                                               offered_qos_profiles=list(qos))
            self._connections[topic] = conn
        elif conn.msgtype != msgtype:
            raise DatasetError(f'{topic} changed type from {conn.msgtype} to {msgtype}')
        return conn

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
            alignment=None if self._alignment is None else
            'recorded' if self.alignments else 'none',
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
            fsync_path(self._sidecar.parent)
        return record

    def abort(self) -> None:
        """Drop everything recorded (a discarded take): nothing is left on disk."""
        self._writer.abort()
        shutil.rmtree(self.path, ignore_errors=True)
        if self._sidecar is not None:
            self._sidecar.unlink(missing_ok=True)
            fsync_path(self._sidecar.parent)
