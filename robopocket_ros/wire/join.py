"""The join: a phone frame's ROS messages (one stamp) put back together as a TimedFrame.

The bridge publishes one phone frame as several messages that all carry the frame's stamp
(``extras/<name>``, ``tracking``, ``camera/image/compressed``, ``gripper``, and ``tcp_pose``
last). Every consumer joins them with :class:`FrameJoin`, under one of two rules chosen per
consumer (docs/topics.md, "The frame join"):

- ``exact`` (live: the validator and the inference node): a frame is the set of messages
  with one stamp; it is complete once its pose, gripper and every part the consumer needs
  (image, tracking, extras streams) have arrived, in any order. At most ``max_pending``
  stamps wait for missing parts; a stamp older than the last completed frame, or pushed
  out by newer ones, is given up and reported by :meth:`FrameJoin.take_dropped` (the
  validator answers each one with an ``incomplete_frame`` verdict, so no frame is lost
  silently).
- ``hold`` (the dataset reader, fed in stamp order with each stamp's pose last): every
  pose is a frame; gripper, image, tracking and each extras stream are the latest at or
  before the pose stamp (zero-order hold), so a 30 Hz pose stream with 10 Hz images gives
  30 Hz frames that each carry the newest image. Where a frame's parts share its stamp —
  what the bridge publishes — both rules give the same frame.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.wire.errors import WireError

JoinRule = Literal['exact', 'hold']
JOIN_RULES: tuple[str, ...] = get_args(JoinRule)
DROPPED_KEPT = 256
"""Given-up stamps kept for :meth:`FrameJoin.take_dropped` (a consumer that never asks
costs no more than this)."""


@dataclass
class _Parts:
    pose: npt.NDArray[np.float64] | None = None
    width: float | None = None
    jpeg: bytes | None = None
    tracking: tuple[str, int] | None = None
    extras: dict[str, npt.NDArray[np.float32]] = field(default_factory=dict)


class FrameJoin:
    """Joins the tcp_pose, gripper, image, tracking and extras messages of a device's frames
    under ``rule`` (module docstring); each ``add_*`` returns the frame it completes."""

    def __init__(self, rule: JoinRule = 'exact', *, need_image: bool = False,
                 need_tracking: bool = False, need_extras: Sequence[str] = (),
                 max_pending: int = 8) -> None:
        if rule not in JOIN_RULES:
            raise WireError(f'join rule {rule!r} not in {JOIN_RULES}')
        if max_pending < 1:
            raise WireError(f'max_pending must be at least 1, got {max_pending}')
        self.rule = rule
        self.need_image = need_image
        self.need_tracking = need_tracking
        self.need_extras: tuple[str, ...] = tuple(need_extras)
        self.max_pending = max_pending
        self._pending: dict[int, _Parts] = {}
        self._held = _Parts()
        self._dropped: deque[int] = deque(maxlen=DROPPED_KEPT)
        self.last_stamp_ns = -1
        self.frames = 0

    # ---- parts -------------------------------------------------------------------------

    def add_pose(self, stamp_ns: int, pose: npt.NDArray[np.float64]) -> TimedFrame | None:
        """A tcp_pose arrived."""
        if self.rule == 'hold':
            return self._hold_frame(stamp_ns, pose)
        parts = self._parts(stamp_ns, has_pose=True)
        if parts is not None:
            parts.pose = pose
        return self._complete(stamp_ns)

    def add_gripper(self, stamp_ns: int, width: float) -> TimedFrame | None:
        """A gripper width arrived."""
        parts = self._target(stamp_ns)
        if parts is not None:
            parts.width = width
        return self._complete(stamp_ns)

    def add_image(self, stamp_ns: int, jpeg: bytes) -> TimedFrame | None:
        """A JPEG image arrived."""
        parts = self._target(stamp_ns)
        if parts is not None:
            parts.jpeg = jpeg
        return self._complete(stamp_ns)

    def add_tracking(self, stamp_ns: int, state: str, features: int) -> TimedFrame | None:
        """A tracking status (state, feature count) arrived."""
        parts = self._target(stamp_ns)
        if parts is not None:
            parts.tracking = (state, features)
        return self._complete(stamp_ns)

    def add_extras(self, name: str, stamp_ns: int, values: npt.NDArray[np.float32]
                   ) -> TimedFrame | None:
        """The values of extras stream ``name`` arrived."""
        parts = self._target(stamp_ns)
        if parts is not None:
            parts.extras[name] = values
        return self._complete(stamp_ns)

    def take_dropped(self) -> list[int]:
        """Stamps of frames whose pose arrived but that were given up incomplete since the
        last call, the newest ``DROPPED_KEPT`` (``exact`` rule; always empty under
        ``hold``)."""
        dropped = list(self._dropped)
        self._dropped.clear()
        return dropped

    # ---- exact ---------------------------------------------------------------------------

    def _target(self, stamp_ns: int) -> _Parts | None:
        if self.rule == 'hold':
            return self._held
        return self._parts(stamp_ns, has_pose=False)

    def _parts(self, stamp_ns: int, has_pose: bool) -> _Parts | None:
        if stamp_ns <= self.last_stamp_ns:
            if has_pose:
                self._dropped.append(stamp_ns)
            return None
        parts = self._pending.get(stamp_ns)
        if parts is None:
            if len(self._pending) >= self.max_pending:
                oldest = min(self._pending)
                if stamp_ns < oldest:       # older than every stamp still waiting: drop it
                    if has_pose:
                        self._dropped.append(stamp_ns)
                    return None
                self._give_up(oldest)
            parts = self._pending[stamp_ns] = _Parts()
        return parts

    def _give_up(self, stamp_ns: int) -> None:
        parts = self._pending.pop(stamp_ns)
        if parts.pose is not None:
            self._dropped.append(stamp_ns)

    def _complete(self, stamp_ns: int) -> TimedFrame | None:
        if self.rule == 'hold':
            return None
        parts = self._pending.get(stamp_ns)
        if parts is None or not self._has_needed(parts) or parts.pose is None:
            return None
        for old in sorted(s for s in self._pending if s < stamp_ns):
            self._give_up(old)
        del self._pending[stamp_ns]
        return self._frame(stamp_ns, parts.pose, parts)

    # ---- shared --------------------------------------------------------------------------

    def _has_needed(self, parts: _Parts) -> bool:
        return (parts.width is not None
                and (parts.jpeg is not None or not self.need_image)
                and (parts.tracking is not None or not self.need_tracking)
                and all(name in parts.extras for name in self.need_extras))

    def _hold_frame(self, stamp_ns: int, pose: npt.NDArray[np.float64]) -> TimedFrame | None:
        if stamp_ns <= self.last_stamp_ns or not self._has_needed(self._held):
            return None
        return self._frame(stamp_ns, pose, self._held)

    def _frame(self, stamp_ns: int, pose: npt.NDArray[np.float64], parts: _Parts
               ) -> TimedFrame:
        assert parts.width is not None
        self.last_stamp_ns = stamp_ns
        state, features = parts.tracking if parts.tracking is not None else (None, None)
        frame = TimedFrame(stamp_ns=stamp_ns, tcp_pose=pose, gripper_width=parts.width,
                           jpeg=parts.jpeg, extras=dict(parts.extras), seq=self.frames,
                           tracking=state, features=features)
        self.frames += 1
        return frame
