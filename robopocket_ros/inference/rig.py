"""The rig query: one query for both arms of a rig under a bimanual policy (docs/policy.md,
*The rig query*).

The rig's queries fire on its left arm's schedule (the left device's
:class:`~robopocket_ros.inference.session.DeviceSession` rules; an intervene on either
phone fires from the left arm's latest frame). :class:`RigPairing` pairs the firing left
frame with the right arm's frame nearest in stamp, by the training pairing's rule and bound
(:mod:`robopocket_ros.wire.pairing`: the nearest, a tie to the earlier, at most
``RIG_PAIR_SLACK_NS`` apart), so a live query sees the pair a bag of the same frames trains
on. It waits for a right frame at or after the left frame's stamp (only then is the
nearest known), but not past ``slack_ns`` of later left frames (the right arm lags or has
stopped: the nearest right frame known then decides).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.domain.trajectory import Trajectory
from robopocket_ros.foresight.uncertainty import PlanSpread, plan_spread
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.inference.session import Trigger
from robopocket_ros.rig.world import rig_in_left_world
from robopocket_ros.wire.pairing import RIG_PAIR_SLACK_NS, nearest_indices

RIGHT_HISTORY = 64
"""Right frames kept to pair with (about 2 s at 30 Hz)."""


@dataclass(frozen=True)
class ArmInput:
    """One arm of a rig query: its device, its frame and robot base in its phone's world."""

    device: str
    frame: TimedFrame
    robot_base: FloatArray | None = None


@dataclass(frozen=True)
class RigInput:
    """What a rig query predicts from: both arms, and the rig's world alignment (the right
    phone's world in the left phone's; None: one shared world)."""

    rig: str
    left: ArmInput
    right: ArmInput
    right_world_in_left: FloatArray | None = None

    @property
    def arms(self) -> tuple[ArmInput, ArmInput]:
        """Left, then right."""
        return self.left, self.right

    def observed(self, arms: Sequence[str]
                 ) -> tuple[dict[str, TimedFrame], dict[str, FloatArray | None]]:
        """Frames and robot bases by the policy's arm names (``arms``: its left arm, then its
        right), in the left arm's world (:func:`~robopocket_ros.rig.world.rig_in_left_world`)."""
        left, right = arms
        return rig_in_left_world(
            {left: self.left.frame, right: self.right.frame},
            {left: self.left.robot_base, right: self.right.robot_base},
            self.right_world_in_left, right)


@dataclass(frozen=True)
class Pairing:
    """A fired left frame with its right frame, or (``right`` None) why there is none."""

    left: TimedFrame
    right: TimedFrame | None
    trigger: Trigger
    reason: str = ''


class RigPairing:
    """Pairs a rig's firing left frames with the right arm's nearest frame (module
    docstring). Not thread-safe: the node calls it under its lock."""

    def __init__(self, slack_ns: int = RIG_PAIR_SLACK_NS) -> None:
        self.slack_ns = slack_ns
        self.rights: deque[TimedFrame] = deque(maxlen=RIGHT_HISTORY)
        self.waiting: tuple[TimedFrame, Trigger] | None = None
        """A left frame that fired, waiting for the right arm to reach its stamp."""

    def on_right(self, frame: TimedFrame) -> Pairing | None:
        """A complete right frame (stamps increase); the waiting left frame's pairing once
        the right arm has reached its stamp."""
        self.rights.append(frame)
        return self._resolve(final=False)

    def on_left(self, frame: TimedFrame, trigger: Trigger | None) -> Pairing | None:
        """A left frame and why it fires (None: it does not); the pairing of a left frame
        once it is decided. While one waits, a later firing waits behind it, except an
        intervene, which takes its place."""
        if self.waiting is not None and trigger != 'intervene':
            if frame.stamp_ns - self.waiting[0].stamp_ns > self.slack_ns:
                return self._resolve(final=True)
            return None
        if trigger is None:
            return None
        self.waiting = (frame, trigger)
        return self._resolve(final=False)

    def _resolve(self, final: bool) -> Pairing | None:
        if self.waiting is None:
            return None
        left, trigger = self.waiting
        if not final and not (self.rights and self.rights[-1].stamp_ns >= left.stamp_ns):
            return None
        self.waiting = None
        if not self.rights:
            return Pairing(left, None, trigger, 'no frame of the right arm yet')
        index = int(nearest_indices([left.stamp_ns], [f.stamp_ns for f in self.rights])[0])
        right = self.rights[index]
        gap_ms = (right.stamp_ns - left.stamp_ns) / 1e6
        if abs(right.stamp_ns - left.stamp_ns) > self.slack_ns:
            return Pairing(left, None, trigger, (
                f"the right arm's frame nearest to the left's is {gap_ms:+.1f} ms from it, "
                f'more than {self.slack_ns / 1e6:g} ms'))
        return Pairing(left, right, trigger)


def arm_spreads(plans: Sequence[Sequence[Trajectory]]) -> list[PlanSpread] | None:
    """Per arm, the spread of its K plans (``plans[arm][k]``), all with one medoid: the
    sample whose waypoints, both arms' together, lie closest to the other samples' (a
    rig's plan is one sample for both arms). None when K = 1."""
    if len(plans[0]) < 2:
        return None
    spreads = [plan_spread(arm) for arm in plans]
    if len(spreads) == 1:
        return spreads
    joined = [Trajectory(np.concatenate([t.poses for t in sample]),
                         np.concatenate([t.widths for t in sample]), sample[0].dt)
              for sample in zip(*plans, strict=True)]
    chosen = plan_spread(joined).chosen
    return [dataclasses.replace(s, chosen=chosen) for s in spreads]
