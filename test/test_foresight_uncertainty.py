"""K sampled plans per query: one batched pass equals K seeded single queries, the medoid,
spread and gripper disagreement of known plans, the per-query seeds, the server's results
and the markers that grow with the spread."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch
from conftest import wait_until
from policy_helpers import (
    goal_config,
    random_observations,
    tiny_image_config,
    tiny_image_normalizer,
    tiny_model,
)

from robopocket_ros.domain.observation import TimedFrame, build_observation, encode_jpeg
from robopocket_ros.domain.trajectory import Trajectory
from robopocket_ros.foresight import GRIP_CLOSED_M, plan_spread
from robopocket_ros.geometry import GeometryError
from robopocket_ros.inference import (
    InferenceError,
    InferenceServer,
    QueryRequest,
    QueryResult,
    foresight_trajectory,
    query_seeds,
)
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.trajectory import (
    COIN_DIAMETER,
    COIN_MAX_DIAMETER,
    trajectory_to_markers,
)
from robopocket_ros.policy import Checkpoint, DiffusionPolicy, Normalizer, PolicyConfig
from robopocket_ros.policy.errors import PolicyError
from robopocket_ros.wire.topics import GRIPPER_STROKE_M

S = 1_000_000_000
SEEDS = [[11, 12, 13, 14], [7, 0, 2**31 - 1, 123456789]]


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


def _unit_normalizer(config: PolicyConfig) -> Normalizer:
    size = config.low_dim_size
    return Normalizer.fit(-np.ones(config.action_dim), np.ones(config.action_dim),
                          np.zeros(size), np.ones(size))


def _assert_samples_equal_seeded_predicts(policy: DiffusionPolicy, atol: float) -> None:
    obs = random_observations(policy.config, len(SEEDS), 5)
    got = policy.sample(obs, SEEDS)
    assert got.shape == (2, 4, 16, 10)
    for b, seeds in enumerate(SEEDS):
        for k, seed in enumerate(seeds):
            np.testing.assert_allclose(got[b, k], policy.predict([obs[b]], seed=seed)[0],
                                       rtol=0, atol=atol)
    assert np.abs(got[0, 0] - got[0, 1]).max() > 1e-3    # other seeds, other plans


@pytest.mark.parametrize('make', [tiny_image_config, goal_config], ids=['image', 'low-dim'])
def test_k_samples_in_one_batch_equal_k_seeded_predict_calls(make: object) -> None:
    cfg = make()  # type: ignore[operator]
    policy = DiffusionPolicy(tiny_model(cfg), _unit_normalizer(cfg), 'v', 'cpu')
    _assert_samples_equal_seeded_predicts(policy, 1e-5)


def test_openvino_samples_equal_its_seeded_predicts_and_eager() -> None:
    cfg = tiny_image_config()
    model, norm = tiny_model(cfg), _unit_normalizer(cfg)
    fast = DiffusionPolicy(model, norm, 'v', 'cpu', backend='openvino')
    _assert_samples_equal_seeded_predicts(fast, 1e-5)
    obs = random_observations(cfg, len(SEEDS), 5)
    eager = DiffusionPolicy(model, norm, 'v', 'cpu')
    np.testing.assert_allclose(fast.sample(obs, SEEDS), eager.sample(obs, SEEDS),
                               rtol=0, atol=1e-4)


def test_sample_needs_k_seeds_for_every_observation() -> None:
    cfg = goal_config()
    policy = DiffusionPolicy(tiny_model(cfg), _unit_normalizer(cfg), 'v', 'cpu')
    obs = random_observations(cfg, 2, 5)
    for seeds in ([[1, 2]], [[1, 2], [3]], [[], []]):
        with pytest.raises(PolicyError, match='one sequence of K >= 1 seeds'):
            policy.sample(obs, seeds)


# -- medoid, spread, disagreement -------------------------------------------------------------

def _plan(ys: np.ndarray, widths: np.ndarray | None = None) -> Trajectory:
    """Waypoint i at x = 0.1·i, y = ys[i], z = 0.3."""
    poses = np.tile(np.eye(4), (len(ys), 1, 1))
    poses[:, 0, 3] = 0.1 * np.arange(len(ys))
    poses[:, 1, 3] = ys
    poses[:, 2, 3] = 0.3
    return Trajectory(poses, np.full(len(ys), 0.08) if widths is None else widths, 0.1)


def test_two_modes_give_their_half_distance_as_spread_and_a_real_plan_as_foresight() -> None:
    ramp = 0.01 * np.arange(5)
    # two plans pass an obstacle on the left, two on the right: the mean goes through it
    plans = [_plan(ramp), _plan(-ramp), _plan(ramp), _plan(-ramp)]
    result = plan_spread(plans)
    np.testing.assert_allclose(result.spread, ramp, atol=1e-12)
    assert result.max_spread == pytest.approx(0.04)
    assert result.samples == 4 and result.chosen == 0     # a tie: the lowest index
    assert result.foresight is plans[0]
    np.testing.assert_array_equal(result.gripper_disagreement, np.zeros(5))


def test_the_medoid_is_the_plan_nearest_the_others_not_the_mean() -> None:
    plans = [_plan(np.full(3, 0.1)), _plan(np.full(3, 0.0)), _plan(np.full(3, 0.01))]
    result = plan_spread(plans)
    # summed distances: 0.1 + 0.09, 0.1 + 0.01, 0.09 + 0.01 (× 3 waypoints): plan 2
    assert result.chosen == 2
    mean = 0.11 / 3
    rms = np.sqrt(((0.1 - mean) ** 2 + mean ** 2 + (0.01 - mean) ** 2) / 3)
    np.testing.assert_allclose(result.spread, np.full(3, rms), atol=1e-12)


def test_gripper_disagreement_is_zero_when_all_agree_and_one_at_an_even_split() -> None:
    ys = np.zeros(4)
    closed, open_ = 0.01, 0.08
    widths = [[open_, closed, closed, closed],
              [open_, open_, closed, closed],
              [open_, open_, open_, closed],
              [open_, open_, open_, GRIP_CLOSED_M - 1e-9]]
    result = plan_spread([_plan(ys, np.array(w)) for w in widths])
    np.testing.assert_allclose(result.gripper_disagreement, [0.0, 0.5, 1.0, 0.0])
    assert GRIP_CLOSED_M == GRIPPER_STROKE_M / 2
    at_threshold = plan_spread([_plan(ys, np.full(4, GRIP_CLOSED_M)), _plan(ys)])
    np.testing.assert_array_equal(at_threshold.gripper_disagreement, np.zeros(4))  # open


def test_one_plan_has_no_spread_and_plans_of_other_lengths_are_refused() -> None:
    one = plan_spread([_plan(np.arange(3.0))])
    assert (one.chosen, one.samples, one.max_spread) == (0, 1, 0.0)
    np.testing.assert_array_equal(one.gripper_disagreement, np.zeros(3))
    with pytest.raises(GeometryError, match='same number of waypoints'):
        plan_spread([_plan(np.zeros(3)), _plan(np.zeros(4))])
    with pytest.raises(GeometryError, match='at least one plan'):
        plan_spread([])


# -- seeds and the server ---------------------------------------------------------------------

def test_query_seeds_are_stable_distinct_and_a_prefix_of_a_larger_k() -> None:
    # pinned: the rule must give the same seeds in every process and on every machine
    assert query_seeds(0, 'pocket_left', 0, 4) == [319693997, 2137641507, 4043077955,
                                                   1062667388]
    assert query_seeds(0, 'pocket_left', 0, 8)[:4] == query_seeds(0, 'pocket_left', 0, 4)
    variants = [query_seeds(0, 'pocket_left', 0, 4), query_seeds(1, 'pocket_left', 0, 4),
                query_seeds(0, 'pocket_right', 0, 4), query_seeds(0, 'pocket_left', 1, 4)]
    assert len({tuple(v) for v in variants}) == 4
    assert all(len(set(v)) == 4 for v in variants)


def _image_frame(stamp_ns: int, seed: int) -> TimedFrame:
    rgb = np.random.default_rng(seed).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    pose = np.eye(4)
    pose[:3, 3] = (0.1 * seed, 0.2, 0.3)
    return TimedFrame(stamp_ns=stamp_ns, tcp_pose=pose, gripper_width=0.04,
                      jpeg=encode_jpeg(rgb), seq=seed)


def _serve(samples: int, seed: int, requests: list[QueryRequest]
           ) -> tuple[list[QueryResult], InferenceServer, DiffusionPolicy]:
    cfg = tiny_image_config()
    checkpoint = Checkpoint(cfg, tiny_image_normalizer(), tiny_model(cfg).state_dict(), 'v1')
    results: list[QueryResult] = []
    lock = threading.Lock()

    def on_result(result: QueryResult) -> None:
        with lock:
            results.append(result)

    server = InferenceServer(on_result, lambda e: None, 'cpu', samples=samples, seed=seed)
    for request in requests:
        server.submit(request)
    server.load(checkpoint.to_bytes(), 'test')
    server.start()
    try:
        wait_until(lambda: len(results) == len(requests), 30.0, 'every result')
    finally:
        server.stop()
    return results, server, DiffusionPolicy.from_checkpoint(checkpoint, 'cpu')


def test_the_server_samples_k_plans_of_every_device_in_one_pass_and_shows_the_medoid() -> None:
    requests = [QueryRequest('a', 3, 'start', _image_frame(S, 1)),
                QueryRequest('b', 0, 'start', _image_frame(2 * S, 2))]
    results, server, policy = _serve(4, 9, requests)
    assert server.batches == 1
    for result in results:
        request = result.request
        unsure = result.uncertainty
        assert unsure is not None and unsure.samples == 4 and result.batch_size == 2
        obs = build_observation(policy.config.observation, request.frame, None)
        want = policy.sample([obs], [query_seeds(9, request.device, request.query, 4)])[0]
        for plan, actions in zip(unsure.trajectories, want, strict=True):
            np.testing.assert_allclose(
                plan.poses, foresight_trajectory(request.frame, actions, policy.config).poses,
                atol=1e-5)
        assert result.trajectory is unsure.foresight
        np.testing.assert_allclose(result.actions, want[unsure.chosen], atol=1e-5)
        assert unsure.spread.shape == (16,) and unsure.max_spread > 0


def test_with_one_sample_the_server_reports_no_spread_and_seeds_the_one_plan() -> None:
    request = QueryRequest('a', 5, 'start', _image_frame(S, 1))
    (result,), _, policy = _serve(1, 0, [request])
    assert result.uncertainty is None and result.trajectory is not None
    obs = build_observation(policy.config.observation, request.frame, None)
    seed = query_seeds(0, 'a', 5, 1)[0]
    np.testing.assert_allclose(result.actions, policy.predict([obs], seed=seed)[0], atol=1e-5)
    with pytest.raises(InferenceError, match='samples must be at least 1'):
        InferenceServer(lambda r: None, lambda e: None, 'cpu', samples=0)


# -- markers ----------------------------------------------------------------------------------

def test_markers_grow_and_redden_with_the_spread_and_stay_as_before_without() -> None:
    traj = _plan(np.zeros(4), np.array([0.0, 0.085, 0.085, 0.085]))
    plain = trajectory_to_markers(traj, 'ns', 5)
    assert trajectory_to_markers(traj, 'ns', 5, spread=np.zeros(4)) == plain
    assert [m.scale.x for m in plain.markers[1:5]] == [COIN_DIAMETER] * 4
    spread = [0.0, 0.01, 0.03, 0.5]
    coins = trajectory_to_markers(traj, 'ns', 5, spread=spread).markers[1:5]
    sizes = [c.scale.x for c in coins]
    assert sizes == pytest.approx([0.02, 0.04, 0.08, COIN_MAX_DIAMETER])
    assert all(c.scale.x == c.scale.y == c.scale.z for c in coins)
    greens = [c.color.g for c in coins[1:]]
    assert greens[0] > greens[1] > greens[2] == 0.0                 # open: green → red
    assert (coins[3].color.r, coins[3].color.b) == (1.0, 0.0)
    with pytest.raises(AdapterError, match='one per waypoint'):
        trajectory_to_markers(traj, 'ns', 5, spread=[0.0, 0.1])
