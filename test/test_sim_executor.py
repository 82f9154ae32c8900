"""Closed-loop evaluation: batched queries, 8 of 16 steps executed, paper scores."""

from __future__ import annotations

import numpy as np
import pytest

from robopocket_ros.domain.observation import Observation, ObservationSpec
from robopocket_ros.sim import (
    SIM_STATE_SPEC,
    ExpertPolicy,
    SimError,
    evaluate,
)


def do_nothing(observations: list[Observation]) -> np.ndarray:
    """Stay where you are with the gripper open."""
    out = np.zeros((len(observations), 16, 10), dtype=np.float32)
    out[:, :, 3] = 1.0
    out[:, :, 7] = 1.0
    out[:, :, 9] = 0.085
    return out


def test_expert_as_policy_scores_one_on_every_layout() -> None:
    result = evaluate(ExpertPolicy(SIM_STATE_SPEC), SIM_STATE_SPEC, range(100, 130))
    assert [s.points for s in result.scores] == [9] * 30
    assert result.mean_score == 1.0 and result.success_rate == 1.0


def test_do_nothing_policy_scores_zero() -> None:
    result = evaluate(do_nothing, SIM_STATE_SPEC, range(10), max_steps=40)
    assert [s.points for s in result.scores] == [0] * 10
    assert result.mean_score == 0.0
    assert [s.steps for s in result.scores] == [40] * 10


class _Counting:
    """Wraps a policy and records the batch size of every call."""

    def __init__(self) -> None:
        self.expert = ExpertPolicy(SIM_STATE_SPEC)
        self.batches: list[int] = []

    def __call__(self, observations: list[Observation]) -> np.ndarray:
        self.batches.append(len(observations))
        return self.expert(observations)


def test_one_batched_query_per_replanning_step_executing_eight_steps() -> None:
    policy = _Counting()
    result = evaluate(policy, SIM_STATE_SPEC, range(6))
    assert policy.batches[0] == 6 and result.queries == len(policy.batches)
    assert policy.batches == sorted(policy.batches, reverse=True)
    longest = max(s.steps for s in result.scores)
    assert len(policy.batches) == -(-longest // 8)


def test_image_observations_are_rendered_for_image_policies() -> None:
    spec = ObservationSpec(image_size=64, tcp_pose=True, gripper=True, extras=('sim_state',))
    seen: list[tuple[int, ...]] = []

    def policy(observations: list[Observation]) -> np.ndarray:
        seen.extend(o.image.shape for o in observations if o.image is not None)
        return do_nothing(observations)

    evaluate(policy, spec, [0, 1], max_steps=8)
    assert seen == [(64, 64, 3), (64, 64, 3)]


def test_actions_of_the_wrong_shape_are_rejected() -> None:
    with pytest.raises(SimError, match=r'expected \(2, >= 8, 10\)'):
        evaluate(lambda obs: np.zeros((2, 4, 10)), SIM_STATE_SPEC, [0, 1])


def test_degenerate_rotations_are_rejected_with_the_episode() -> None:
    with pytest.raises(SimError, match=r'seed 5.*undecodable'):
        evaluate(lambda obs: np.zeros((1, 16, 10)), SIM_STATE_SPEC, [5])
