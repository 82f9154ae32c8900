"""Reading episodes back: raw messages, time-aligned frames, the AR replay trajectory."""

from __future__ import annotations

import bisect
import dataclasses
import logging
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from robopocket_ros.dataset.catalogue.root import EpisodeRecord, read_bag_meta
from robopocket_ros.dataset.cdr import RawMessage, deserialize
from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.dataset.meta import EpisodeMeta
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.domain.verdict import Verdict
from robopocket_ros.geometry import matrix_to_pose7
from robopocket_ros.wire.decode import pose_matrix_of, recorded_verdicts
from robopocket_ros.wire.errors import PartError
from robopocket_ros.wire.intake import Part, PartKind, add_part, decode_part
from robopocket_ros.wire.join import FrameJoin
from robopocket_ros.wire.topics import (
    EXTRAS_PREFIX,
    EXTRAS_TYPE,
    GRIPPER,
    IMAGE,
    ROBOT_BASE,
    TCP_POSE,
    VALIDITY,
    device_topic,
)

LOG = logging.getLogger(__name__)

HOLD_SLACK_NS = 5_000_000
"""Resampling counts a frame up to 5 ms after a tick as "at" the tick: phone stamps jitter
by a few ms, and 30 Hz stamps fall a hair before the 10 Hz ticks they belong to."""


def hold_indices(stamps: Sequence[int], ticks: Sequence[int], slack_ns: int = 0) -> list[int]:
    """For each tick, the index of the latest stamp at or before ``tick + slack_ns`` (-1 if
    none): the zero-order hold that resamples a stream (``stamps`` sorted ascending)."""
    return [bisect.bisect_right(stamps, t + slack_ns) - 1 for t in ticks]


def tick_stamps(first_ns: int, last_ns: int, period_ns: int,
                slack_ns: int = HOLD_SLACK_NS) -> list[int]:
    """Ticks every ``period_ns`` from ``first_ns`` while a frame can still be held for them."""
    if period_ns <= 0:
        raise DatasetError(f'resampling period must be positive, got {period_ns} ns')
    return list(range(first_ns, last_ns + slack_ns + 1, period_ns))


class EpisodeReader:
    """A finished episode bag opened for reading (a context manager)."""

    def __init__(self, bag: Path | str | EpisodeRecord) -> None:
        self.path = bag.path if isinstance(bag, EpisodeRecord) else Path(bag)
        self.meta: EpisodeMeta = read_bag_meta(self.path)
        self._reader = Reader(self.path)
        try:
            self._reader.open()
        except ReaderError as exc:
            raise DatasetError(f'cannot open episode bag {self.path}: {exc}') from exc

    def close(self) -> None:
        """Close the bag."""
        self._reader.close()

    def __enter__(self) -> EpisodeReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def topics(self) -> dict[str, tuple[str, int]]:
        """``topic -> (message type, message count)``."""
        return {c.topic: (c.msgtype, c.msgcount) for c in self._reader.connections}

    def offered_qos(self) -> dict[str, list[Qos]]:
        """``topic -> the publisher QoS profiles recorded for it``."""
        return {c.topic: list(c.ext.offered_qos_profiles) for c in self._reader.connections
                if isinstance(c.ext, ConnectionExtRosbag2)}

    def messages(self, topics: Sequence[str] | None = None) -> Iterator[RawMessage]:
        """Recorded messages in log-time order, optionally only those of ``topics``."""
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        for conn, log_ns, data in self._reader.messages(connections=conns):
            yield RawMessage(conn.topic, conn.msgtype, log_ns, bytes(data))

    def _device(self, device: str | None) -> str:
        if device is None:
            if len(self.meta.devices) != 1:
                raise DatasetError(f'episode {self.meta.episode_id} records devices '
                                   f'{list(self.meta.devices)}: name one')
            return self.meta.devices[0]
        if device not in self.meta.devices:
            raise DatasetError(f'episode {self.meta.episode_id} has no device {device!r}')
        return device

    def robot_base(self, device: str | None = None) -> npt.NDArray[np.float64] | None:
        """The last robot base pose (4×4, world) recorded for the device, or None."""
        topic = device_topic(self._device(device), ROBOT_BASE)
        last = None
        for msg in self.messages([topic]):
            last = deserialize(msg.data, msg.msgtype)
        return None if last is None else pose_matrix_of(last.pose)

    def frames(self, device: str | None = None, images: bool = True) -> list[TimedFrame]:
        """The device's frames in stamp order, one per recorded ``tcp_pose`` (see
        :func:`align_frames`); ``images=False`` leaves the JPEGs out."""
        dev = self._device(device)
        wanted = [t for t in self.topics() if frame_topic(dev, t, images)]
        return align_frames(self.messages(wanted), dev, images)


def frame_topic(device: str, topic: str, images: bool = True) -> bool:
    """Whether ``topic`` feeds the device's frames: pose, gripper, validity, extras, image."""
    if topic in (device_topic(device, TCP_POSE), device_topic(device, GRIPPER),
                 device_topic(device, VALIDITY)):
        return True
    if topic == device_topic(device, IMAGE):
        return images
    return topic.startswith(device_topic(device, EXTRAS_PREFIX))


def align_frames(messages: Iterable[RawMessage], device: str,
                 images: bool = True) -> list[TimedFrame]:
    """A device's frames from its recorded messages, one per ``tcp_pose``.

    The frame contract's ``hold`` join (robopocket_ros.wire.join): gripper, image and each
    extras stream are the latest at or before the pose stamp, by header stamp (the bridge
    stamps a phone frame's messages alike, so they normally match exactly; log time never
    decides which frame a message belongs to). ``valid`` and ``seq`` are the validator's
    verdict for the stamp; without one, the frame is valid and ``seq`` is its index.
    Frames before the first gripper message are left out. Messages of other topics are
    ignored; a malformed frame message or verdict status is skipped with a warning, as the
    live nodes skip it (it never loses the episode).
    """
    dev = device
    kinds: dict[str, PartKind] = {device_topic(dev, TCP_POSE): 'tcp_pose',
                                  device_topic(dev, GRIPPER): 'gripper',
                                  device_topic(dev, IMAGE): 'image'}
    validity_topic = device_topic(dev, VALIDITY)
    extras_root = device_topic(dev, EXTRAS_PREFIX)
    parts: list[Part] = []
    verdicts: dict[int, Verdict] = {}
    skipped = 0
    for raw in messages:
        if not frame_topic(dev, raw.topic, images):
            continue
        msg = deserialize(raw.data, raw.msgtype)
        if raw.topic == validity_topic:
            verdicts.update((v.stamp_ns, v) for v in recorded_verdicts(msg) if v.device == dev)
            continue
        kind = kinds.get(raw.topic, 'extras')
        if kind == 'extras' and raw.msgtype != EXTRAS_TYPE:
            raise DatasetError(
                f'{raw.topic} is recorded as {raw.msgtype}, not {EXTRAS_TYPE}: extras '
                'without a header cannot be matched to their frames (see '
                'docs/dataset.md, "Extras")')
        try:
            parts.append(decode_part(kind, msg, raw.topic[len(extras_root):]
                                     if kind == 'extras' else ''))
        except PartError as exc:     # the live nodes ignore such a message too
            skipped += 1
            if skipped == 1:
                LOG.warning('%s at %d ns ignored: %s', raw.topic, raw.log_ns, exc)
    if skipped > 1:
        LOG.warning('%d malformed frame messages of %s ignored', skipped, dev)
    join = FrameJoin('hold')
    frames: list[TimedFrame] = []
    # Stamp order, each stamp's pose after its other parts: what the hold join expects.
    for part in sorted(parts, key=lambda p: (p.stamp_ns, p.kind == 'tcp_pose')):
        frame = add_part(join, part)
        if frame is None:
            continue
        verdict = verdicts.get(frame.stamp_ns)
        frames.append(dataclasses.replace(
            frame, seq=verdict.seq if verdict is not None else len(frames),
            valid=verdict.valid if verdict is not None else True))
    return frames


def replay_trajectory(episode_id: str, frames: Sequence[TimedFrame],
                      dt: float = 0.1) -> dict[str, Any]:
    """The ``replay`` JSON for AR Trajectory Replay: poses (world, ``[x,y,z,qx,qy,qz,qw]``),
    gripper widths and validity every ``dt`` seconds (zero-order hold on the frames)."""
    if dt <= 0:
        raise DatasetError(f'replay dt must be positive, got {dt}')
    if not frames:
        return {'episode': episode_id, 'poses': [], 'gripper': [], 'valid': [], 'dt': dt}
    stamps = [f.stamp_ns for f in frames]
    ticks = tick_stamps(stamps[0], stamps[-1], round(dt * 1e9))
    picks = [frames[i] for i in hold_indices(stamps, ticks, HOLD_SLACK_NS)]
    pose7 = matrix_to_pose7(np.stack([f.tcp_pose for f in picks]))
    return {
        'episode': episode_id,
        'poses': [[round(float(v), 6) for v in row] for row in pose7],
        'gripper': [round(float(f.gripper_width), 6) for f in picks],
        'valid': [bool(f.valid) for f in picks],
        'dt': dt,
    }
