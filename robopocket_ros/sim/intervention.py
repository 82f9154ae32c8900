"""The scripted operator's intervention rule (HG-DAgger style), pure logic.

The operator watches the policy's plan (the foresight) and compares it with the expert's
plan from the same state. When they disagree it takes over, the expert controls for a short
correction, and control goes back to the policy once the error is fixed; only the expert's
segment is recorded. In the prototype (docs/design.md) disagreement on the gripper
command (open/closed on more than 4 of 16 steps) did nearly all the triggering; a generous
position threshold (15 cm) is a backstop for a policy that stalls with the gripper open.

That operator knows the expert's exact plan, which no person holding a phone does. The
``spread`` trigger uses only what the phone draws: it takes over where the foresight's
sampled plans lie far apart (:mod:`robopocket_ros.foresight.uncertainty`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.world import GRIP_THRESHOLD

Trigger = Literal['expert', 'spread']
TRIGGERS: tuple[Trigger, ...] = get_args(Trigger)


@dataclass(frozen=True)
class InterventionRule:
    """When to take over and when to hand back."""

    gripper_steps: int = 4
    """Take over when the plans disagree on open/closed at MORE than this many steps."""
    position_threshold: float | None = 0.15
    """Also take over when a waypoint is farther than this (m) from the expert's (None: off).

    A generous backstop for a policy that stalls or wanders with the gripper open: it fires
    far less often than the gripper rule (it lies above the plan deviation the prototype's
    base policy showed nearly all the time)."""
    horizon: int = 16
    """Steps of each plan that are compared."""
    min_correction_steps: int = 16
    """Expert-controlled steps before handing back is considered."""
    max_correction_steps: int = 48
    """Hand back after this many expert steps even if the policy still disagrees."""
    trigger: Trigger = 'expert'
    """``expert``: the plans disagree (the rules above); ``spread``: a compared waypoint's
    spread (the foresight's sampled plans) exceeds ``spread_threshold``, the expert's plan
    unseen. Either way the policy "agrees" again when the trigger is off."""
    spread_threshold: float = 0.03
    """Metres; the ``spread`` trigger's take-over level."""

    def __post_init__(self) -> None:
        if self.horizon < 1 or not 0 <= self.gripper_steps < self.horizon:
            raise SimError(f'need horizon >= 1 and 0 <= gripper_steps < horizon: {self}')
        if not 1 <= self.min_correction_steps <= self.max_correction_steps:
            raise SimError(f'need 1 <= min_correction_steps <= max_correction_steps: {self}')
        if self.position_threshold is not None and not self.position_threshold > 0:
            raise SimError(f'position_threshold must be positive or None: {self}')
        if self.trigger not in TRIGGERS or not self.spread_threshold > 0:
            raise SimError(f'need trigger in {TRIGGERS} and spread_threshold > 0: {self}')


@dataclass(frozen=True)
class PlanComparison:
    """How a policy plan differs from the expert's over the compared steps."""

    gripper_disagreements: int
    max_position_error: float
    triggered: bool
    max_spread: float | None = None
    """The largest spread of the compared waypoints (None: the plan came without one)."""


def compare_plans(policy_positions: npt.ArrayLike, policy_widths: npt.ArrayLike,
                  expert_positions: npt.ArrayLike, expert_widths: npt.ArrayLike,
                  rule: InterventionRule | None = None,
                  spread: npt.ArrayLike | None = None) -> PlanComparison:
    """Compare two plans given as TCP positions (N, 3) and width commands (N,) in one frame;
    ``spread`` (N,) is the policy plan's per-waypoint spread (the ``spread`` trigger needs
    it)."""
    r = rule or InterventionRule()
    pp = np.asarray(policy_positions, dtype=np.float64)[:r.horizon]
    ep = np.asarray(expert_positions, dtype=np.float64)[:r.horizon]
    pw = np.asarray(policy_widths, dtype=np.float64)[:r.horizon]
    ew = np.asarray(expert_widths, dtype=np.float64)[:r.horizon]
    n = min(len(pp), len(ep), len(pw), len(ew))
    if n == 0 or pp.shape[1:] != (3,) or ep.shape[1:] != (3,):
        raise SimError(f'plans must be non-empty (N, 3) positions with (N,) widths; got '
                       f'{pp.shape}, {pw.shape} and {ep.shape}, {ew.shape}')
    disagree = int(np.count_nonzero((pw[:n] < GRIP_THRESHOLD) != (ew[:n] < GRIP_THRESHOLD)))
    error = float(np.linalg.norm(pp[:n] - ep[:n], axis=1).max())
    widest = None
    if spread is not None:
        widest = float(np.asarray(spread, dtype=np.float64)[:min(n, r.horizon)].max())
    if r.trigger == 'spread':
        if widest is None:
            raise SimError("the 'spread' trigger needs the plan's spread (sample K > 1 plans)")
        triggered = widest > r.spread_threshold
    else:
        triggered = disagree > r.gripper_steps or (
            r.position_threshold is not None and error > r.position_threshold)
    return PlanComparison(gripper_disagreements=disagree, max_position_error=error,
                          triggered=triggered, max_spread=widest)


class Decision(enum.Enum):
    """What the operator does next."""

    FOLLOW = 'follow'
    """Keep following the policy."""
    TAKE_OVER = 'take_over'
    """Press intervene and start recording a correction: the expert controls from now."""
    CORRECT = 'correct'
    """Keep correcting."""
    HAND_BACK = 'hand_back'
    """Stop the correction's recording; the policy controls again."""


class InterventionOperator:
    """The follow / correct state machine of one scripted operator."""

    def __init__(self, rule: InterventionRule | None = None) -> None:
        self.rule = rule or InterventionRule()
        self.correcting = False
        self.correction_steps = 0
        self._policy_agrees = False

    def on_plan(self, comparison: PlanComparison) -> Decision:
        """A new policy plan arrived (compared with the expert's from the same state)."""
        if not self.correcting:
            if comparison.triggered:
                self.correcting = True
                self.correction_steps = 0
                self._policy_agrees = False
                return Decision.TAKE_OVER
            return Decision.FOLLOW
        self._policy_agrees = not comparison.triggered
        return Decision.CORRECT

    def on_expert_step(self) -> Decision:
        """The expert executed one control step of the correction."""
        if not self.correcting:
            raise SimError('on_expert_step called while the policy is in control')
        self.correction_steps += 1
        done = self.correction_steps >= self.rule.max_correction_steps or (
            self.correction_steps >= self.rule.min_correction_steps and self._policy_agrees)
        if done:
            self.correcting = False
            return Decision.HAND_BACK
        return Decision.CORRECT
