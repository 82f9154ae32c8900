"""Frame intake: a frame message decoded into a :class:`Part` and fed to a :class:`FrameJoin`.

The one way every consumer turns a device's frame messages into frames: the live nodes
(through ``nodes/kit/intake.py``, which subscribes the topics) and the bag reader call
:func:`decode_part` on each message and :func:`add_part` with what it gives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.wire.decode import (
    extras_of,
    gripper_of,
    jpeg_of,
    pose_of,
    stamp_of,
    tracking_of,
)
from robopocket_ros.wire.errors import PartError, WireError
from robopocket_ros.wire.join import FrameJoin
from robopocket_ros.wire.topics import WORLD_FRAME

PartKind = Literal['tcp_pose', 'gripper', 'image', 'tracking', 'extras']


@dataclass(frozen=True, eq=False)
class Part:
    """One decoded frame message: its kind, stamp and value (an extras stream's also its
    ``name``)."""

    kind: PartKind
    stamp_ns: int
    value: Any
    name: str = ''


def decode_part(kind: PartKind, msg: Any, name: str = '', world_only: bool = False) -> Part:
    """The part a frame message carries; ``world_only`` refuses a tcp_pose outside
    ``world``. Raises :class:`PartError`."""
    try:
        if kind == 'tcp_pose':
            pose, stamp_ns, frame_id = pose_of(msg)
            if world_only and frame_id != WORLD_FRAME:
                raise PartError(kind, f'tcp_pose is in frame {frame_id!r}, expected '
                                f'{WORLD_FRAME!r}', stamp_ns, wrong_frame=True)
            return Part(kind, stamp_ns, pose)
        if kind == 'gripper':
            width, stamp_ns = gripper_of(msg)
            return Part(kind, stamp_ns, width)
        if kind == 'image':
            jpeg, stamp_ns = jpeg_of(msg)
            return Part(kind, stamp_ns, jpeg)
        if kind == 'tracking':
            state, features, stamp_ns = tracking_of(msg)
            return Part(kind, stamp_ns, (state, features))
        values, stamp_ns = extras_of(msg)
        return Part(kind, stamp_ns, values, name)
    except PartError:
        raise
    except WireError as exc:
        raise PartError(kind, str(exc), _stamp_or_zero(msg)) from exc


def _stamp_or_zero(msg: Any) -> int:
    """The stamp of a message's header (a tracking status has none), or 0."""
    try:
        return stamp_of(msg.header)
    except (WireError, AttributeError):
        return 0


def add_part(join: FrameJoin, part: Part) -> TimedFrame | None:
    """Feed a part to the join; the frame it completes, if any."""
    if part.kind == 'tcp_pose':
        return join.add_pose(part.stamp_ns, part.value)
    if part.kind == 'gripper':
        return join.add_gripper(part.stamp_ns, part.value)
    if part.kind == 'image':
        return join.add_image(part.stamp_ns, part.value)
    if part.kind == 'tracking':
        state, features = part.value
        return join.add_tracking(part.stamp_ns, state, features)
    return join.add_extras(part.name, part.stamp_ns, part.value)
