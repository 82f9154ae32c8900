"""The HG-DAgger operator: take over on disagreement, short corrections, hand back."""

from __future__ import annotations

import numpy as np
import pytest

from robopocket_ros.domain.observation import Observation
from robopocket_ros.sim import (
    SIM_STATE_SPEC,
    Decision,
    ExpertPolicy,
    InterventionOperator,
    InterventionRule,
    PlanComparison,
    SimError,
    collect_corrections,
    compare_plans,
    evaluate,
)

OPEN, CLOSED = 0.085, 0.0


def _plans(policy_widths: list[float], expert_widths: list[float],
           offset: float = 0.0) -> PlanComparison:
    n = len(policy_widths)
    positions = np.zeros((n, 3))
    shifted = positions + np.array([offset, 0.0, 0.0])
    return compare_plans(shifted, policy_widths, positions, expert_widths)


def test_four_gripper_disagreements_do_not_trigger_five_do() -> None:
    expert = [OPEN] * 10 + [CLOSED] * 6
    assert not _plans([OPEN] * 14 + [CLOSED] * 2, expert).triggered
    five = _plans([OPEN] * 15 + [CLOSED], expert)
    assert five.gripper_disagreements == 5 and five.triggered


def test_a_held_block_width_counts_as_closed() -> None:
    assert _plans([0.04] * 16, [CLOSED] * 16).gripper_disagreements == 0


def test_position_backstop_triggers_beyond_its_threshold() -> None:
    assert not _plans([OPEN] * 16, [OPEN] * 16, offset=0.14).triggered
    far = _plans([OPEN] * 16, [OPEN] * 16, offset=0.16)
    assert far.triggered and far.max_position_error == pytest.approx(0.16)
    rule = InterventionRule(position_threshold=None)
    assert not compare_plans(np.zeros((16, 3)) + 1.0, [OPEN] * 16, np.zeros((16, 3)),
                             [OPEN] * 16, rule).triggered


def test_operator_corrects_at_least_the_minimum_then_hands_back_when_policy_agrees() -> None:
    op = InterventionOperator(InterventionRule(min_correction_steps=4, max_correction_steps=10))
    agree = PlanComparison(0, 0.0, False)
    disagree = PlanComparison(8, 0.0, True)
    assert op.on_plan(agree) is Decision.FOLLOW
    assert op.on_plan(disagree) is Decision.TAKE_OVER
    assert op.on_plan(agree) is Decision.CORRECT
    assert [op.on_expert_step() for _ in range(4)] == [Decision.CORRECT] * 3 + [
        Decision.HAND_BACK]
    assert not op.correcting and op.correction_steps == 4


def test_operator_hands_back_at_the_maximum_even_if_policy_still_disagrees() -> None:
    op = InterventionOperator(InterventionRule(min_correction_steps=2, max_correction_steps=5))
    disagree = PlanComparison(8, 0.0, True)
    op.on_plan(disagree)
    op.on_plan(disagree)
    assert [op.on_expert_step() for _ in range(5)][-1] is Decision.HAND_BACK


def test_expert_step_while_following_is_an_error() -> None:
    with pytest.raises(SimError, match='policy is in control'):
        InterventionOperator().on_expert_step()


def test_rule_rejects_inconsistent_bounds() -> None:
    with pytest.raises(SimError, match='min_correction_steps'):
        InterventionRule(min_correction_steps=20, max_correction_steps=10)


def test_following_the_expert_records_no_corrections() -> None:
    run = collect_corrections(ExpertPolicy(SIM_STATE_SPEC), SIM_STATE_SPEC, range(5))
    assert run.segments == () and run.expert_steps == 0
    assert [s.points for s in run.scores] == [9] * 5


def _stall(observations: list[Observation]) -> np.ndarray:
    out = np.zeros((len(observations), 16, 10), dtype=np.float32)
    out[:, :, 3] = 1.0
    out[:, :, 7] = 1.0
    out[:, :, 9] = OPEN
    return out


def test_a_stalling_policy_gets_short_corrections_that_finish_the_task() -> None:
    rule = InterventionRule()
    seeds = list(range(6))
    run = collect_corrections(_stall, SIM_STATE_SPEC, seeds, rule=rule)
    assert run.segments and all(s.kind == 'correction' for s in run.segments)
    assert all(s.steps <= rule.max_correction_steps for s in run.segments)
    assert all(s.steps >= rule.min_correction_steps or s.states[-1].solved
               for s in run.segments)
    assert [s.points for s in run.scores] == [9] * 6
    assert evaluate(_stall, SIM_STATE_SPEC, seeds, max_steps=40).mean_score == 0.0
    # Each segment starts where the previous control step left the world.
    first = run.segments[0]
    assert [s.step for s in first.states] == list(range(first.states[0].step,
                                                        first.states[0].step + first.steps + 1))


class _NeverClosesOnGreen:
    """The expert, except that it keeps the gripper open while green is the next block."""

    def __init__(self) -> None:
        self.expert = ExpertPolicy(SIM_STATE_SPEC)

    def __call__(self, observations: list[Observation]) -> np.ndarray:
        out = self.expert(observations)
        for i, obs in enumerate(observations):
            if obs.low_dim[10 + 15 + 9 + 1] > 0.5:      # sim_state 'next_green'
                out[i, :, 9] = OPEN
        return out


def test_control_goes_back_once_the_policy_agrees_again() -> None:
    rule = InterventionRule(position_threshold=None)
    run = collect_corrections(_NeverClosesOnGreen(), SIM_STATE_SPEC, range(4), rule=rule)
    assert [s.points for s in run.scores] == [9] * 4
    assert sorted(s.seed for s in run.segments) == [0, 1, 2, 3]
    for segment in run.segments:
        assert rule.min_correction_steps <= segment.steps < rule.max_correction_steps
        # Taken over where green was next; handed back once green was grasped (the plans
        # agree again when only the last few steps of carrying it remain, or after it).
        last = segment.states[-1]
        assert segment.states[0].next_block == 1 and segment.states[0].held == -1
        assert last.held == 1 or last.next_block == 2
