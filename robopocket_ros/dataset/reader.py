"""Reading episodes back: raw messages, time-aligned frames, the AR replay trajectory."""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from robopocket_ros.dataset.cdr import RawMessage, deserialize, verdicts_of
from robopocket_ros.dataset.meta import DatasetError, EpisodeMeta
from robopocket_ros.dataset.store import EpisodeRecord, read_bag_meta
from robopocket_ros.geometry import matrix_from_pose7, matrix_to_pose7
from robopocket_ros.observation import TimedFrame
from robopocket_ros.verdict import Verdict
from robopocket_ros.wire.topics import (
    EXTRAS_PREFIX,
    GRIPPER,
    IMAGE,
    ROBOT_BASE,
    TCP_POSE,
    VALIDITY,
    device_topic,
)

GRIPPER_JOINT = 'gripper_width'
EXTRAS_TYPE = 'sensor_msgs/msg/JointState'
"""The message type of every ``extras/<name>`` stream (stamped; see docs/topics.md)."""


def _pose7(pose: Any) -> list[float]:
    p, q = pose.position, pose.orientation
    return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]


def _pose_matrix(pose: Any) -> npt.NDArray[np.float64]:
    return matrix_from_pose7(_pose7(pose))


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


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
        return None if last is None else _pose_matrix(last.pose)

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
    """A device's time-aligned frames from its recorded messages, one per ``tcp_pose``.

    Gripper, image and each extras stream are the latest at or before the pose stamp, by
    header stamp (the bridge stamps a phone frame's messages alike, so they normally match
    exactly; log time never decides which frame a message belongs to). ``valid`` is the
    validator's
    verdict for the stamp, True where none was recorded. Frames before the first gripper
    message are left out. Messages of other topics are ignored.
    """
    dev = device
    pose_topic, grip_topic = device_topic(dev, TCP_POSE), device_topic(dev, GRIPPER)
    image_topic, validity_topic = device_topic(dev, IMAGE), device_topic(dev, VALIDITY)
    extras_root = device_topic(dev, EXTRAS_PREFIX)
    pose_rows: list[tuple[int, list[float]]] = []
    grips: list[tuple[int, float]] = []
    jpegs: list[tuple[int, bytes]] = []
    extras_raw: dict[str, list[tuple[int, npt.NDArray[np.float32]]]] = {}
    verdicts: dict[int, Verdict] = {}
    for raw in messages:
        if not frame_topic(dev, raw.topic, images):
            continue
        msg = deserialize(raw.data, raw.msgtype)
        if raw.topic == pose_topic:
            pose_rows.append((_stamp(msg.header), _pose7(msg.pose)))
        elif raw.topic == grip_topic:
            names = list(msg.name)
            if GRIPPER_JOINT in names:
                grips.append((_stamp(msg.header),
                              float(msg.position[names.index(GRIPPER_JOINT)])))
        elif raw.topic == image_topic:
            jpegs.append((_stamp(msg.header), bytes(msg.data)))
        elif raw.topic == validity_topic:
            for v in verdicts_of(msg):
                if v.device == dev:
                    verdicts[v.stamp_ns] = v
        else:
            name = raw.topic[len(extras_root):]
            extras_raw.setdefault(name, []).append(_extras_sample(raw, msg))
    pose_rows.sort(key=lambda p: p[0])
    matrices = matrix_from_pose7(np.array([r[1] for r in pose_rows], dtype=np.float64)
                                 .reshape(len(pose_rows), 7))
    poses = [(stamp, matrices[i]) for i, (stamp, _) in enumerate(pose_rows)]
    grips.sort(key=lambda g: g[0])
    jpegs.sort(key=lambda j: j[0])
    pose_stamps = [p[0] for p in poses]
    ticks = pose_stamps
    grip_at = hold_indices([g[0] for g in grips], ticks)
    jpeg_at = hold_indices([j[0] for j in jpegs], ticks)
    for samples in extras_raw.values():
        samples.sort(key=lambda e: e[0])
    extras_at = {name: hold_indices([e[0] for e in samples], ticks)
                 for name, samples in extras_raw.items()}
    frames = []
    for i, (stamp, pose) in enumerate(poses):
        if grip_at[i] < 0:
            continue
        extras = {name: extras_raw[name][at[i]][1] for name, at in extras_at.items()
                  if at[i] >= 0}
        verdict = verdicts.get(stamp)
        frames.append(TimedFrame(
            stamp_ns=stamp, tcp_pose=pose, gripper_width=grips[grip_at[i]][1],
            jpeg=jpegs[jpeg_at[i]][1] if jpeg_at[i] >= 0 else None,
            extras=extras, seq=verdict.seq if verdict is not None else i,
            valid=verdict.valid if verdict is not None else True,
        ))
    return frames


def _extras_sample(raw: RawMessage, msg: Any) -> tuple[int, npt.NDArray[np.float32]]:
    """``(header stamp, values)`` of a recorded extras message (a stamped JointState)."""
    if raw.msgtype != EXTRAS_TYPE:
        raise DatasetError(
            f'{raw.topic} is recorded as {raw.msgtype}, not {EXTRAS_TYPE}: extras without '
            f'a header cannot be matched to their frames (see docs/dataset.md, "Extras")')
    values = np.asarray(msg.position, dtype=np.float64)
    if values.shape != (len(msg.name),):
        raise DatasetError(f'{raw.topic} at {raw.log_ns} ns has {len(msg.name)} names but '
                           f'{values.size} positions')
    return _stamp(msg.header), values.astype(np.float32)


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
