"""Robot model, DLS IK and feasibility checks on the default Rizon 4 + Robotiq description."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from robopocket_ros.kinematics import (
    JOINT_LIMIT,
    JOINT_VELOCITY,
    NEAR_SINGULARITY,
    OUT_OF_WORKSPACE,
    SINGULARITY,
    UNREACHABLE,
    FeasibilityChecker,
    FeasibilityConfig,
    KinematicsError,
    RobotModel,
    condition_number,
    solve_ik,
)
from robopocket_ros.util.paths import config_file
from robopocket_ros.validator.defaults import RIZON4_HOME

HOME = np.array(RIZON4_HOME)
DT_NS = 16_666_667  # 60 Hz


@pytest.fixture(scope='module')
def model() -> RobotModel:
    return RobotModel(config_file('rizon4_robotiq.urdf'))


def checker(model: RobotModel, seed: np.ndarray = HOME, **kwargs: object) -> FeasibilityChecker:
    return FeasibilityChecker(model, FeasibilityConfig(seed=tuple(seed), **kwargs))  # type: ignore[arg-type]


def test_default_model_matches_published_home_pose(model: RobotModel) -> None:
    assert model.joint_names == tuple(f'joint{i}' for i in range(1, 8))
    flange = model.fk(HOME) @ np.linalg.inv(model.fixed_offset('flange'))
    np.testing.assert_allclose(flange[:3, 3], [0.687, -0.113, 0.3266], atol=1e-3)
    np.testing.assert_allclose(flange[:3, 2], [0.0, 0.0, -1.0], atol=1e-6)  # z down
    tcp = model.fk(HOME)
    np.testing.assert_allclose(tcp[:3, 3], flange[:3, 3] + 0.2 * flange[:3, 2], atol=1e-9)
    np.testing.assert_allclose(model.velocity_limit[[0, 2, 4]], [2.0944, 2.4435, 4.8869])


def test_raw_condition_number_at_home_is_the_published_9_3(model: RobotModel) -> None:
    # Unscaled (length 1 m) 6×7 flange Jacobian, as published (docs/validator.md, Kinematics).
    flange = RobotModel(model.urdf_path, tip_frame='flange')
    assert condition_number(flange.fk_jacobian(HOME)[1], 1.0) == pytest.approx(9.26, abs=0.05)


def test_jacobian_is_the_derivative_of_fk_in_the_base_frame(model: RobotModel) -> None:
    q = HOME + 0.1
    _, jac = model.fk_jacobian(q)
    eps = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = eps
        a, b = model.fk(q - dq), model.fk(q + dq)
        np.testing.assert_allclose(jac[:3, j], (b[:3, 3] - a[:3, 3]) / (2 * eps), atol=1e-6)
        omega = pin.log3(b[:3, :3] @ a[:3, :3].T) / (2 * eps)
        np.testing.assert_allclose(jac[3:, j], omega, atol=1e-6)


def test_tip_offset_moves_the_tcp_along_the_flange_z(model: RobotModel) -> None:
    offset = np.eye(4)
    offset[2, 3] = -0.05
    shorter = RobotModel(model.urdf_path, tip_offset=offset)
    delta = model.fk(HOME)[:3, 3] - shorter.fk(HOME)[:3, 3]
    np.testing.assert_allclose(delta, [0.0, 0.0, -0.05], atol=1e-7)  # flange z points down


def test_unknown_frame_error_lists_the_frames(model: RobotModel) -> None:
    with pytest.raises(KinematicsError, match=r"frame 'tool0' is not in .*'flange'"):
        RobotModel(model.urdf_path, tip_frame='tool0')


def test_moving_base_frame_is_rejected(model: RobotModel) -> None:
    with pytest.raises(KinematicsError, match="moves with joint 'joint1'"):
        RobotModel(model.urdf_path, base_frame='link1')


def test_missing_urdf_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(KinematicsError, match='does not exist'):
        RobotModel(tmp_path / 'nope.urdf')


def test_warm_started_ik_reaches_1mm_half_degree_in_99_percent_of_frames(
        model: RobotModel) -> None:
    rng = np.random.default_rng(7)
    good = total = 0
    for _ in range(30):
        lo, hi = model.lower + 0.4, model.upper - 0.4
        q0 = rng.uniform(lo, hi)
        amp = rng.uniform(0.05, 0.35, 7)
        freq = rng.uniform(0.1, 0.6, 7)
        phase = rng.uniform(0.0, 2 * np.pi, 7)
        q_prev = q0 + rng.normal(0.0, 0.02, 7)
        for k in range(90):
            t = k / 60.0
            q = q0 + amp * (np.sin(2 * np.pi * freq * t + phase) - np.sin(phase))
            target = model.fk(q)
            result = solve_ik(model, target, q_prev)
            pose = model.fk(result.q)  # independent FK check of the solution
            pos_err = np.linalg.norm(pose[:3, 3] - target[:3, 3])
            rot_err = np.degrees(np.linalg.norm(pin.log3(pose[:3, :3].T @ target[:3, :3])))
            good += int(pos_err <= 1e-3 and rot_err <= 0.5)
            total += 1
            q_prev = result.q
    assert good / total >= 0.99


def out_and_back(model: RobotModel, frames: int = 240) -> tuple[list[np.ndarray], list[float]]:
    """Home TCP moving out along +x at 0.12 m/s and back; flange distance from the centre."""
    start = model.fk(HOME)
    flange_in_tip = np.linalg.inv(model.fixed_offset('flange'))
    poses, distances = [], []
    for k in range(frames):
        pose = start.copy()
        pose[0, 3] += 0.002 * min(k, frames - k)
        poses.append(pose)
        distances.append(float(np.linalg.norm((pose @ flange_in_tip)[:3, 3] - [0, 0, 0.365])))
    return poses, distances


def test_path_leaving_workspace_is_flagged_exactly_where_it_leaves(model: RobotModel) -> None:
    poses, distances = out_and_back(model)
    expected = [k for k, d in enumerate(distances) if d > 0.8]
    assert expected == list(range(53, 188))
    feas = checker(model, workspace_radius=0.8)
    results = [feas.check(pose, k * DT_NS).result for k, pose in enumerate(poses)]
    assert [k for k, r in enumerate(results) if r.reasons] == expected
    assert all(results[k].reasons == (OUT_OF_WORKSPACE,) for k in expected)


def test_default_sphere_is_where_the_stretched_arm_turns_singular(model: RobotModel) -> None:
    poses, distances = out_and_back(model)
    outside = [k for k, d in enumerate(distances) if d > 0.89]
    assert outside == list(range(98, 143))
    feas = checker(model)
    results = [feas.check(pose, k * DT_NS).result for k, pose in enumerate(poses)]
    assert [k for k, r in enumerate(results) if OUT_OF_WORKSPACE in r.reasons] == outside
    invalid = [k for k, r in enumerate(results) if not r.valid]
    # Just before the boundary the stretched arm is singular: flagged, a few frames early.
    early = [k for k in invalid if k not in outside]
    assert all(results[k].reasons == (SINGULARITY,) for k in early)
    assert all(92 <= k < 98 or 143 <= k < 149 for k in early)
    assert all(results[k].valid for k in range(0, 92))


def test_out_of_workspace_frames_skip_ik(model: RobotModel) -> None:
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.3]
    check = checker(model).check(far, 0)
    assert check.joints is None
    # The flange is 0.2 m behind the TCP, along its z axis: (2.0, 0.0, 0.1).
    assert check.result.metrics['workspace_distance'] == pytest.approx(np.hypot(2.0, 0.265))


def test_path_through_wrist_singularity_flagged_there(model: RobotModel) -> None:
    # Joint 5 at -90°, joint 6 sweeping through 1.86 rad where the wrist axes line up.
    q6 = np.linspace(1.0, 2.8, 109)
    path = [np.r_[HOME[:4], -np.pi / 2, v, 0.0] for v in q6]
    feas = checker(model, seed=path[0])
    checks = [feas.check(model.fk(q), k * DT_NS) for k, q in enumerate(path)]
    invalid = [k for k, c in enumerate(checks) if not c.result.valid]
    warned = [k for k, c in enumerate(checks) if c.result.reasons]
    crossing = int(np.argmin(np.abs(q6 - 1.86)))
    assert crossing == 52
    assert invalid == list(range(36, 74))
    assert all(checks[k].result.reasons == (SINGULARITY,) for k in invalid)
    assert all(checks[k].result.metrics['condition_number'] >= 30 for k in invalid)
    assert set(invalid) < set(warned)
    assert warned == list(range(warned[0], warned[-1] + 1))
    assert 0 < warned[0] < invalid[0] and invalid[-1] < warned[-1] < 108
    assert all(checks[k].result.reasons == (NEAR_SINGULARITY,)
               for k in warned if k not in invalid)
    assert max(c.result.metrics['ik_position_error'] for c in checks) < 1e-3


def test_joint_within_margin_of_its_limit_is_flagged(model: RobotModel) -> None:
    q_in, q_edge = HOME.copy(), HOME.copy()
    q_in[0] = model.upper[0] - 0.2
    q_edge[0] = model.upper[0] - 0.05
    assert JOINT_LIMIT not in checker(model, seed=q_in).check(model.fk(q_in), 0).result.reasons
    edge = checker(model, seed=q_edge).check(model.fk(q_edge), 0).result
    assert edge.reasons == (JOINT_LIMIT,)
    assert edge.metrics['joint_limit_distance'] == pytest.approx(0.05, abs=1e-3)


def test_joint_velocity_above_limit_at_data_rate_is_flagged(model: RobotModel) -> None:
    feas = checker(model)
    fast = HOME.copy()
    fast[0] += 0.08  # joint 1 (limit 2.0944 rad/s) turning 0.08 rad in 1/60 s: 4.8 rad/s
    slow = fast.copy()
    slow[0] += 0.01  # 0.6 rad/s
    results = [feas.check(model.fk(q), k * DT_NS).result
               for k, q in enumerate([HOME, fast, slow])]
    assert [r.reasons for r in results] == [(), (JOINT_VELOCITY,), ()]
    # The redundant arm spreads the TCP motion over several joints: the worst is > 1.
    assert results[1].metrics['joint_velocity_ratio'] > 1.0
    assert results[2].metrics['joint_velocity_ratio'] < 0.5


def test_pose_beyond_reach_inside_sphere_is_unreachable(model: RobotModel) -> None:
    # Inside the sphere but pointing the gripper straight up next to the base: no solution.
    pose = np.eye(4)
    pose[:3, 3] = [0.05, 0.0, 0.05]
    result = checker(model).check(pose, 0).result
    assert UNREACHABLE in result.reasons
    assert result.metrics['ik_position_error'] > 0.005


def test_seed_of_wrong_length_is_rejected(model: RobotModel) -> None:
    with pytest.raises(KinematicsError, match='seed has 3 joints'):
        FeasibilityChecker(model, FeasibilityConfig(seed=(0.0, 0.0, 0.0)))


def test_stream_back_in_reach_is_solved_again_within_the_retry_period(
        model: RobotModel) -> None:
    stuck = np.eye(4)
    stuck[:3, 3] = [0.05, 0.0, 0.05]  # unreachable, inside the sphere
    home = model.fk(HOME)
    feas = checker(model, cold_retry_every=10)
    frames = [stuck] * 5 + [home] * 20
    results = [feas.check(pose, k * DT_NS).result for k, pose in enumerate(frames)]
    assert all(UNREACHABLE in r.reasons for r in results[:5])
    first_valid = next(k for k, r in enumerate(results) if r.valid)
    assert 5 <= first_valid <= 15
    assert all(r.valid for r in results[first_valid:])
