"""Inference core without ROS: frame assembly, query rules, the batching worker, overlays."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from conftest import wait_until
from policy_helpers import goal_config, tiny_image_config, tiny_image_normalizer, tiny_model

from robopocket_ros.domain.actions import decode_actions
from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.observation import (
    TimedFrame,
    build_observation,
    decode_jpeg,
    encode_jpeg,
)
from robopocket_ros.domain.trajectory import Trajectory
from robopocket_ros.foresight import (
    camera_optical_pose,
    draw_foresight,
    project_points,
    render_overlay,
)
from robopocket_ros.geometry import (
    arkit_camera_to_world_optical,
    matrix_from_pose7,
    tcp_from_arkit_camera,
)
from robopocket_ros.inference import (
    DeviceSession,
    InferenceServer,
    ModelEvent,
    Plan,
    QueryRequest,
    QueryResult,
    QueryRules,
    foresight_trajectory,
)
from robopocket_ros.policy import Checkpoint, Normalizer

S = 1_000_000_000


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (x, y, z)
    return pose


def _frame(stamp_ns: int, x: float = 0.0, seq: int = 0) -> TimedFrame:
    return TimedFrame(stamp_ns=stamp_ns, tcp_pose=_pose(x), gripper_width=0.05, seq=seq)


def _plan(x_end: float, stamp_ns: int = 0) -> Plan:
    poses = np.stack([_pose(x_end * (i + 1) / 16) for i in range(16)])
    return Plan(0, stamp_ns, Trajectory(poses, np.full(16, 0.05), 0.1, stamp_ns))


def test_first_frame_after_episode_start_fires_a_start_query() -> None:
    session = DeviceSession('d', QueryRules(query_outside_episodes=False))
    assert session.on_frame(_frame(0), 8, 0.1) is None
    session.on_episode(EpisodeEvent('start', 'e', 'd', 1))
    assert session.on_frame(_frame(S), 8, 0.1) == 'start'
    assert session.start_query() == 0
    assert session.on_frame(_frame(2 * S), 8, 0.1) is None  # query out: nothing more


def test_time_rule_fires_once_exec_horizon_times_dt_has_passed() -> None:
    session = DeviceSession('d', QueryRules('time'))
    session.armed = None
    session.plan = _plan(0.5, stamp_ns=S)
    assert session.on_frame(_frame(S + 799_000_000), 8, 0.1) is None
    assert session.on_frame(_frame(S + 800_000_000), 8, 0.1) == 'horizon'


def test_pose_rule_fires_when_the_tcp_reaches_the_exec_horizon_waypoint() -> None:
    session = DeviceSession('d', QueryRules('pose', reach_distance_m=0.02))
    session.armed = None
    session.plan = _plan(0.32)  # waypoint 8 (index 7) at x = 0.16
    assert session.on_frame(_frame(10 * S, x=0.13), 8, 0.1) is None
    assert session.on_frame(_frame(10 * S + 1, x=0.145), 8, 0.1) == 'horizon'


def test_either_rule_fires_on_whichever_comes_first() -> None:
    session = DeviceSession('d', QueryRules('either'))
    session.armed = None
    session.plan = _plan(0.32)
    assert session.on_frame(_frame(100_000_000, x=0.16), 8, 0.1) == 'horizon'
    assert session.on_frame(_frame(800_000_000, x=0.0), 8, 0.1) == 'horizon'


def test_intervene_preempts_the_query_out_and_its_answer_is_not_shown() -> None:
    session = DeviceSession('d')
    session.on_frame(_frame(0), 8, 0.1)
    first = session.start_query()
    assert session.on_intervene() == 'intervene'
    second = session.start_query()
    assert session.finish_query(first, _plan(0.1)) is False
    assert session.plan is None
    assert session.finish_query(second, _plan(0.2)) is True
    assert session.plan is not None and session.in_flight is None


def test_intervene_before_any_frame_arms_the_next_frame() -> None:
    session = DeviceSession('d', QueryRules(query_outside_episodes=False))
    assert session.on_intervene() is None
    assert session.on_frame(_frame(0), 8, 0.1) is None  # not recording, but armed…
    session.on_episode(EpisodeEvent('start', 'e', 'd', 1))
    assert session.on_frame(_frame(1), 8, 0.1) == 'start'


def test_foresight_waypoints_are_the_actions_decoded_from_the_frame_pose() -> None:
    cfg = goal_config()
    frame = TimedFrame(stamp_ns=5 * S, tcp_pose=_pose(1.0, 2.0, 3.0), gripper_width=0.05)
    actions = np.zeros((16, 10), np.float32)
    actions[:, 0] = np.arange(16) * 0.01
    actions[:, 3] = actions[:, 7] = 1.0
    actions[:, 9] = 0.04
    traj = foresight_trajectory(frame, actions, cfg)
    poses, widths = decode_actions(frame.tcp_pose, actions)
    np.testing.assert_allclose(traj.poses, poses)
    np.testing.assert_allclose(traj.poses[15, :3, 3], [1.15, 2.0, 3.0], atol=1e-6)
    assert traj.stamps_ns()[0] == 5 * S + 100_000_000
    assert traj.stamps_ns()[15] == 5 * S + 1_600_000_000
    np.testing.assert_allclose(traj.widths, widths)


def _image_frame(stamp_ns: int, seed: int) -> TimedFrame:
    rgb = np.random.default_rng(seed).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    return TimedFrame(stamp_ns=stamp_ns, tcp_pose=_pose(0.1 * seed), gripper_width=0.04,
                      jpeg=encode_jpeg(rgb), seq=seed)


def test_queries_waiting_together_go_through_one_batched_forward_pass() -> None:
    cfg = tiny_image_config()
    data = Checkpoint(cfg, tiny_image_normalizer(), tiny_model(cfg).state_dict(),
                      'v1').to_bytes()
    results: list[QueryResult] = []
    events: list[ModelEvent] = []
    lock = threading.Lock()

    def on_result(r: QueryResult) -> None:
        with lock:
            results.append(r)

    server = InferenceServer(on_result, events.append, 'cpu')
    for i, device in enumerate(('a', 'b', 'c')):
        server.submit(QueryRequest(device, 0, 'start', _image_frame(i * S, i)))
    server.submit(QueryRequest('c', 1, 'intervene', _image_frame(5 * S, 3)))  # replaces c/0
    server.load(data, 'test')
    server.start()
    try:
        wait_until(lambda: len(results) == 3, 30.0, 'three results')
    finally:
        server.stop()
    assert server.batches == 1
    assert sorted((r.request.device, r.request.query, r.batch_size) for r in results) == [
        ('a', 0, 3), ('b', 0, 3), ('c', 1, 3)]
    assert all(r.model_version == 'v1' and r.trajectory is not None for r in results)
    assert events == [ModelEvent('v1', None)]


def test_listeners_get_every_result_with_the_observation_the_policy_was_given() -> None:
    cfg = tiny_image_config()
    data = Checkpoint(cfg, tiny_image_normalizer(), tiny_model(cfg).state_dict(),
                      'v1').to_bytes()
    owner: list[QueryResult] = []
    heard: list[QueryResult] = []
    server = InferenceServer(owner.append, lambda e: None, 'cpu')
    server.add_listener(heard.append)
    frame = _image_frame(S, 2)
    base = _pose(0.3)
    server.submit(QueryRequest('a', 0, 'start', frame, base))
    server.submit(QueryRequest('b', 0, 'start', _frame(S)))          # no image: fails
    server.load(data, 'test')
    server.start()
    try:
        wait_until(lambda: len(heard) == 2, 30.0, 'two results heard')
    finally:
        server.stop()
    assert heard == owner
    good, bad = sorted(heard, key=lambda r: r.request.device)
    want = build_observation(cfg.observation, frame, base)
    assert good.observation is not None and good.observation.image is not None
    np.testing.assert_array_equal(good.observation.image, want.image)
    np.testing.assert_array_equal(good.observation.low_dim, want.low_dim)
    assert bad.trajectory is None and bad.observation is None


def test_a_rejected_checkpoint_is_reported_and_the_old_model_keeps_serving() -> None:
    cfg = goal_config()
    norm = Normalizer.fit(-np.ones(10), np.ones(10), np.zeros(3), np.ones(3))
    good = Checkpoint(cfg, norm, tiny_model(cfg).state_dict(), 'v1').to_bytes()
    bad = bytearray(Checkpoint(cfg, norm, tiny_model(cfg, 1).state_dict(), 'v2').to_bytes())
    bad[-50] ^= 0x10
    events: list[ModelEvent] = []
    server = InferenceServer(lambda r: None, events.append, 'cpu')
    server.start()
    try:
        server.load(good, 'first')
        wait_until(lambda: server.version == 'v1', 30.0, 'v1 serving')
        server.load(bytes(bad), 'second')
        wait_until(lambda: len(events) == 2, 30.0, 'rejection')
    finally:
        server.stop()
    assert events[0] == ModelEvent('v1', None)
    assert events[1].version == 'v1' and events[1].source == 'second'
    assert events[1].rejected is not None and 'sha256 mismatch' in events[1].rejected
    assert server.version == 'v1'


def test_a_query_without_the_image_the_policy_needs_fails_with_a_reason() -> None:
    cfg = tiny_image_config()
    data = Checkpoint(cfg, tiny_image_normalizer(), tiny_model(cfg).state_dict(),
                      'v1').to_bytes()
    results: list[QueryResult] = []
    server = InferenceServer(results.append, lambda e: None, 'cpu')
    server.submit(QueryRequest('a', 0, 'start', _frame(0)))
    server.load(data, 'test')
    server.start()
    try:
        wait_until(lambda: results, 30.0, 'failed result')
    finally:
        server.stop()
    assert results[0].trajectory is None
    assert 'has no image but the policy needs one' in results[0].error


# -- projection -----------------------------------------------------------------------------

PINHOLE = CameraModel('pinhole', 640, 480, 500.0, 500.0, 320.0, 240.0)
FISHEYE = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0, (0.0, 0.0, 0.0, 0.0))


def test_pinhole_projection_puts_the_optical_axis_at_the_principal_point() -> None:
    uv, vis = project_points(PINHOLE, np.eye(4), [[0.0, 0.0, 2.0], [0.2, -0.1, 1.0],
                                                  [0.0, 0.0, -1.0]])
    np.testing.assert_allclose(uv[:2], [[320.0, 240.0], [420.0, 190.0]], atol=1e-9)
    assert vis.tolist() == [True, True, False]


def test_fisheye_projection_is_equidistant_radius_f_theta() -> None:
    theta = np.deg2rad(60.0)
    point = [np.sin(theta), 0.0, np.cos(theta)]
    uv, vis = project_points(FISHEYE, np.eye(4), [point])
    assert uv[0, 0] == pytest.approx(320.0 + 300.0 * theta, abs=1e-6)
    assert uv[0, 1] == pytest.approx(240.0, abs=1e-9)
    assert vis.tolist() == [True]


def test_camera_optical_pose_inverts_the_bridge_tcp_composition() -> None:
    cam = matrix_from_pose7([0.3, 1.2, -0.4, 0.1, 0.7, -0.2, 0.6])
    tcp_in_cam = matrix_from_pose7([0.0, -0.05, -0.12, 0.0, 0.0, 0.0, 1.0])
    tcp = tcp_from_arkit_camera(cam, tcp_in_cam)
    np.testing.assert_allclose(camera_optical_pose(tcp, tcp_in_cam),
                               arkit_camera_to_world_optical(cam), atol=1e-12)


def test_overlay_draws_coins_where_the_waypoints_project() -> None:
    rgb = np.zeros((240, 320, 3), np.uint8)
    poses = np.stack([_pose(0.0, 0.0, 1.0), _pose(0.1, 0.0, 1.0)])
    traj = Trajectory(poses, np.array([0.0, 0.085]), 0.1)
    out = decode_jpeg(render_overlay(encode_jpeg(rgb), PINHOLE, np.eye(4), traj, quality=95))
    # Image is half the camera's size: intrinsics scale, so (320, 240) → (160, 120).
    assert out[120, 160, 0] > 200 and out[120, 160, 1] < 60   # closed: red
    assert out[120, 185, 1] > 200 and out[120, 185, 0] < 60   # open (x 0.1 m → +25 px): green
    assert out[10, 10].max() < 20
    same = draw_foresight(rgb, np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0))
    assert np.array_equal(same, rgb)




def test_a_degenerate_predicted_rotation_keeps_the_tcp_orientation() -> None:
    frame = TimedFrame(stamp_ns=0, tcp_pose=_pose(1.0), gripper_width=0.05)
    actions = np.ones((16, 10), np.float32)  # 6-D columns (1,1,1), (1,1,1): parallel
    traj = foresight_trajectory(frame, actions, goal_config())
    np.testing.assert_allclose(traj.poses[:, :3, :3], np.broadcast_to(np.eye(3), (16, 3, 3)))
    np.testing.assert_allclose(traj.poses[:, :3, 3], np.broadcast_to([2.0, 1.0, 1.0], (16, 3)))


def test_negative_predicted_widths_are_clipped_at_zero() -> None:
    frame = TimedFrame(stamp_ns=0, tcp_pose=_pose(), gripper_width=0.0)
    actions = np.zeros((16, 10), np.float32)
    actions[:, 3] = actions[:, 7] = 1.0
    actions[:, 9] = np.linspace(-0.01, 0.02, 16)
    traj = foresight_trajectory(frame, actions, goal_config())
    assert traj.widths.min() == 0.0
    assert traj.widths[-1] == pytest.approx(0.02)


def test_a_failed_query_re_arms_its_trigger_for_the_next_frame() -> None:
    session = DeviceSession('d', QueryRules(query_outside_episodes=False))
    session.on_episode(EpisodeEvent('start', 'e', 'd', 1))
    assert session.on_frame(_frame(0), 8, 0.1) == 'start'
    query = session.start_query()
    assert session.finish_query(query, None, 'start') is True
    assert session.on_frame(_frame(1), 8, 0.1) == 'start'


def test_of_several_checkpoints_waiting_only_the_newest_is_loaded() -> None:
    cfg = goal_config()
    norm = Normalizer.fit(-np.ones(10), np.ones(10), np.zeros(3), np.ones(3))
    events: list[ModelEvent] = []
    server = InferenceServer(lambda r: None, events.append, 'cpu')
    for version in ('v1', 'v2', 'v3'):
        server.load(Checkpoint(cfg, norm, tiny_model(cfg).state_dict(), version).to_bytes(),
                    version)
    server.start()
    try:
        wait_until(lambda: events, 30.0, 'a swap')
    finally:
        server.stop()
    assert events == [ModelEvent('v3', None)]
