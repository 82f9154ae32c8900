"""How the two arms of a rig take line up, in time and in space (docs/rigs.md).

Both phones' frames are stamped in the server clock by the bridge, so a frame of the left
arm and the right arm's frame nearest to it in stamp were captured that far apart (phones
capturing at the same instants: the clock-sync error of the two phones together).

Each phone tracks in its own AR world; a rig take records the rig's world alignment, the
right phone's world in the left phone's (``/rig/<rig>/right_world_in_left``), whenever the
rig aligner published one (:func:`rig_alignments`). The alignment in force at a stamp is
the newest published at or before it, and before the first one, the first. A take without
one assumes one shared world.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robopocket_ros.dataset.cdr import deserialize
from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.dataset.reading.reader import EpisodeReader
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.geometry import GeometryError, matrix_from_pose7
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.rig.world import frame_in_world
from robopocket_ros.wire.pairing import RIG_PAIR_SLACK_NS, IntArray, nearest_indices
from robopocket_ros.wire.topics import RIG_RIGHT_IN_LEFT, device_world_frame, split_rig_topic


@dataclass(frozen=True)
class FramePairs:
    """Each left frame's stamp with the stamp of the right frame nearest to it (ns)."""

    left_ns: IntArray
    right_ns: IntArray

    @property
    def offsets_ns(self) -> IntArray:
        """Right stamp minus left stamp, per left frame."""
        return self.right_ns - self.left_ns

    def percentiles_ms(self, *qs: float) -> list[float]:
        """Percentiles of the absolute offsets in milliseconds (100: the largest)."""
        if not len(self.left_ns):
            raise DatasetError('no frame pairs')
        return [float(v) for v in np.percentile(np.abs(self.offsets_ns) / 1e6, qs)]


def pair_nearest(left_ns: Sequence[int], right_ns: Sequence[int]) -> FramePairs:
    """Pair each left stamp with the nearest right stamp (a tie takes the earlier one)."""
    if not len(right_ns):
        raise DatasetError('no right frames to pair with')
    right = np.sort(np.asarray(right_ns, dtype=np.int64))
    return FramePairs(np.asarray(left_ns, dtype=np.int64),
                      right[nearest_indices(left_ns, right)])


def rig_frame_pairs(reader: EpisodeReader) -> FramePairs:
    """The frame pairs of a rig episode (``devices`` = [left, right], docs/dataset.md)."""
    devices = reader.meta.devices
    if len(devices) != 2:
        raise DatasetError(f'episode {reader.meta.episode_id} is not a rig take: it records '
                           f'{list(devices)}')
    left, right = ([f.stamp_ns for f in reader.frames(d, images=False)] for d in devices)
    if not left:
        raise DatasetError(f'episode {reader.meta.episode_id} has no frames of {devices[0]}')
    return pair_nearest(left, right)


@dataclass(frozen=True)
class RigAlignments:
    """A rig episode's recorded world alignments: the right phone's world in the left
    phone's (4×4, ``p_left = T · p_right``), each from its publish time (its log time)."""

    stamps_ns: IntArray          # (N,) ascending
    transforms: FloatArray       # (N, 4, 4)

    def at(self, stamps_ns: Sequence[int]) -> FloatArray:
        """The alignment in force at each stamp (M, 4, 4): the newest published at or
        before it; before the first, the first."""
        index = np.searchsorted(self.stamps_ns, np.asarray(stamps_ns, dtype=np.int64),
                                side='right') - 1
        return self.transforms[np.clip(index, 0, None)]


def rig_alignments(reader: EpisodeReader) -> RigAlignments | None:
    """The world alignments a rig episode recorded, None if it recorded none (or is not a
    rig take): its arms then share one world. An alignment that does not join the
    episode's two devices' worlds (``<left>/world → <right>/world``) is refused."""
    meta = reader.meta
    if len(meta.devices) != 2:
        return None
    wanted = [t for t in reader.topics() if split_rig_topic(t) == (meta.rig, RIG_RIGHT_IN_LEFT)]
    frames = tuple(device_world_frame(d) for d in meta.devices)
    stamps, transforms = [], []
    for msg in reader.messages(wanted):
        value = deserialize(msg.data, msg.msgtype)
        joins = (str(value.header.frame_id), str(value.child_frame_id))
        if joins != frames:
            raise DatasetError(f'episode {meta.episode_id}: {msg.topic} joins {joins[0]} → '
                               f'{joins[1]}, not its devices\' {frames[0]} → {frames[1]}')
        t, q = value.transform.translation, value.transform.rotation
        try:
            transforms.append(matrix_from_pose7([t.x, t.y, t.z, q.x, q.y, q.z, q.w]))
        except GeometryError as exc:
            raise DatasetError(f'episode {meta.episode_id}: {msg.topic} at {msg.log_ns} ns: '
                               f'{exc}') from exc
        stamps.append(msg.log_ns)
    if not stamps:
        return None
    return RigAlignments(np.asarray(stamps, dtype=np.int64), np.stack(transforms))


def paired_rig_frames(left: Sequence[TimedFrame], right: Sequence[TimedFrame],
                      slack_ns: int = RIG_PAIR_SLACK_NS,
                      alignments: RigAlignments | None = None,
                      ) -> tuple[list[TimedFrame], list[TimedFrame]]:
    """The left frames and, index for index, the right frame nearest to each in stamp
    (both in stamp order).

    Both frames of a pair further than ``slack_ns`` apart are marked invalid, so no training
    window spans them. Without frames of either arm there are no pairs. With
    ``alignments``, each right frame's TCP pose is in the left phone's world (mapped by the
    alignment in force at its stamp); without, as recorded (one shared world).
    """
    if not left or not right:
        return [], []
    picks = nearest_indices([f.stamp_ns for f in left], [f.stamp_ns for f in right])
    lefts, rights = [], []
    for frame, index in zip(left, picks.tolist(), strict=True):
        other = right[index]
        if abs(other.stamp_ns - frame.stamp_ns) > slack_ns:
            frame = dataclasses.replace(frame, valid=False)
            other = dataclasses.replace(other, valid=False)
        lefts.append(frame)
        rights.append(other)
    if alignments is not None:
        worlds = alignments.at([f.stamp_ns for f in rights])
        rights = [frame_in_world(f, w) for f, w in zip(rights, worlds, strict=True)]
    return lefts, rights
