"""Closed-loop evaluation of a bimanual policy: the scripted expert as the policy bags the
bar, and the rig observation is the one training builds."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from robopocket_ros.domain.actions import encode_arm_actions
from robopocket_ros.domain.observation import Observation, ObservationSpec
from robopocket_ros.geometry import pose9_to_matrix
from robopocket_ros.sim.bimanual import (
    BIMANUAL_STATE_DIM,
    BIMANUAL_STATE_EXTRA,
    BimanualConfig,
    BimanualState,
    BimanualWorld,
)
from robopocket_ros.sim.bimanual_executor import evaluate_bimanual, observe_rig
from robopocket_ros.sim.bimanual_expert import plan_bimanual
from robopocket_ros.sim.errors import SimError

SPEC = ObservationSpec(image_size=None, tcp_pose=True, gripper=True,
                       extras=(BIMANUAL_STATE_EXTRA,), arms=('left', 'right'))
CONFIG = BimanualConfig()
HORIZON = 16


def state_of(observation: Observation) -> BimanualState:
    """The world state an observation was built from (both TCPs, widths, both arms'
    ``bimanual_state``): what the expert needs to plan."""
    low = np.asarray(observation.low_dim, dtype=np.float64)
    tcps = np.stack([CONFIG.robot_base_pose(i) @ pose9_to_matrix(low[9 * i:9 * i + 9])
                     for i in range(2)])
    extras = [low[29 + i * BIMANUAL_STATE_DIM:29 + (i + 1) * BIMANUAL_STATE_DIM]
              for i in range(2)]
    ends = np.stack([tcps[i, :3, 3] + tcps[i, :3, :3] @ extras[i][0:3] for i in range(2)])
    bag = tcps[0, :3, 3] + tcps[0, :3, :3] @ extras[0][6:9]
    return BimanualState(tcps=tcps, widths=(float(low[27]), float(low[28])),
                         closed=(extras[0][11] > 0.5, extras[1][11] > 0.5),
                         held=(extras[0][9] > 0.5, extras[1][9] > 0.5), ends=ends, bag=bag,
                         in_bag=False)


def expert_predict(observations: list[Observation]) -> npt.NDArray[np.float32]:
    """The bimanual expert's next 16 steps of both arms, as 20-value actions."""
    out = []
    for observation in observations:
        state = state_of(observation)
        windows = [p.window(state.tcps[i], state.widths[i], HORIZON)
                   for i, p in enumerate(plan_bimanual(state, CONFIG.bar))]
        out.append(encode_arm_actions(list(state.tcps), [w[0] for w in windows],
                                      [w[1] for w in windows]))
    return np.stack(out)


def test_the_expert_as_the_policy_scores_at_least_0_9() -> None:
    seeds = list(range(1_000_000, 1_000_020))
    result = evaluate_bimanual(expert_predict, SPEC, seeds, CONFIG, exec_horizon=8)
    assert result.seeds == tuple(seeds) and len(result.scores) == 20
    assert result.mean_score >= 0.9, [s.points for s in result.scores]
    assert result.success_rate >= 0.9
    assert 0 < result.queries <= 15           # batched: one query per replanning step


def test_the_observation_round_trips_the_state() -> None:
    world = BimanualWorld.from_seed(7, CONFIG)
    state = world.state
    back = state_of(observe_rig(state, SPEC, CONFIG))
    np.testing.assert_allclose(back.tcps, state.tcps, atol=1e-5)
    np.testing.assert_allclose(back.ends, state.ends, atol=1e-5)
    np.testing.assert_allclose(back.bag, state.bag, atol=1e-5)
    assert back.held == state.held and back.closed == state.closed


def test_a_policy_that_returns_single_arm_actions_is_refused() -> None:
    with pytest.raises(SimError, match='expected'):
        evaluate_bimanual(lambda obs: np.zeros((len(obs), 16, 10)), SPEC, [1], CONFIG)
    with pytest.raises(SimError, match='state only'):
        observe_rig(BimanualWorld.from_seed(1, CONFIG).state,
                    ObservationSpec(image_size=16, arms=('left', 'right')), CONFIG)
