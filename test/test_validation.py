"""DeviceValidator: tracking + kinematics per frame, robot base placement, episode summary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robopocket_ros.domain.verdict import EpisodeSummary, Level, Verdict
from robopocket_ros.geometry import GeometryError
from robopocket_ros.kinematics import FeasibilityConfig, RobotModel
from robopocket_ros.msg_adapters.diagnostics import verdicts_to_array
from robopocket_ros.tracking import POSITION_JUMP
from robopocket_ros.util.paths import config_file
from robopocket_ros.validator.defaults import RIZON4_HOME
from robopocket_ros.validator.device import BAD_POSE, GRIPPER_RANGE, DeviceValidator
from robopocket_ros.wire.decode import verdicts_of

HOME = RIZON4_HOME
DT_NS = 16_666_667


@pytest.fixture(scope='module')
def model() -> RobotModel:
    return RobotModel(config_file('rizon4_robotiq.urdf'))


def robot_base() -> np.ndarray:
    """The robot placed 1 m ahead of the world origin, turned 90° about z, 0.1 m down."""
    base = np.eye(4)
    base[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    base[:3, 3] = [1.0, 0.0, -0.1]
    return base


def smooth_path(model: RobotModel, frames: int = 180) -> list[np.ndarray]:
    """World TCP poses: a 6 cm circle and a slow tilt around the home pose, base placed."""
    home = robot_base() @ model.fk(np.array(HOME))
    poses = []
    for k in range(frames):
        t = k * DT_NS * 1e-9
        pose = home.copy()
        pose[:3, 3] += [0.06 * math.sin(math.pi * t), 0.06 * (1 - math.cos(math.pi * t)), 0.0]
        a = 0.2 * math.sin(math.pi * t / 2)
        tilt = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)],
                         [0.0, math.sin(a), math.cos(a)]])
        pose[:3, :3] = pose[:3, :3] @ tilt
        poses.append(pose)
    return poses


def validator(model: RobotModel) -> DeviceValidator:
    return DeviceValidator('pocket_left', model, feasibility=FeasibilityConfig(seed=HOME),
                           robot_base=robot_base())


def run(v: DeviceValidator, poses: list[np.ndarray], states: list[str] | None = None,
        width: float = 0.04) -> list[Verdict]:
    return [v.check(p, 1_000_000_000 + k * DT_NS, states[k] if states else 'normal', 250,
                    width) for k, p in enumerate(poses)]


def test_smooth_reachable_path_is_valid_in_every_frame(model: RobotModel) -> None:
    verdicts = run(validator(model), smooth_path(model))
    assert [v.reasons for v in verdicts if v.reasons] == []
    assert all(v.valid and v.level == Level.OK for v in verdicts)
    assert [v.seq for v in verdicts] == list(range(180))
    assert verdicts[7].stamp_ns == 1_000_000_000 + 7 * DT_NS
    assert max(v.metrics['ik_position_error'] for v in verdicts) < 1e-3
    assert all(v.joints is not None and len(v.joints) == 7 for v in verdicts)


def test_teleport_of_5_cm_is_a_position_jump_at_that_frame_only(model: RobotModel) -> None:
    poses = smooth_path(model, 120)
    for k in range(70, 120):
        poses[k][:3, 3] += [0.0, 0.05, 0.0]
    verdicts = run(validator(model), poses)
    assert [v.seq for v in verdicts if not v.valid] == [70]
    assert POSITION_JUMP in verdicts[70].reasons


def test_tracking_limited_frames_are_flagged(model: RobotModel) -> None:
    states = ['normal'] * 90
    states[40:50] = ['limited_relocalizing'] * 10
    verdicts = run(validator(model), smooth_path(model, 90), states)
    assert [v.seq for v in verdicts if not v.valid] == list(range(40, 53))
    assert verdicts[45].reasons == ('tracking_limited_relocalizing',)


def test_joint_solution_is_in_the_robot_base_frame(model: RobotModel) -> None:
    v = validator(model)
    pose = robot_base() @ model.fk(np.array(HOME))
    verdict = v.check(pose, 0)
    assert verdict.joints is not None
    np.testing.assert_allclose(model.fk(np.array(verdict.joints)), model.fk(np.array(HOME)),
                               atol=1e-4)


def test_moving_the_robot_base_changes_reachability(model: RobotModel) -> None:
    v = validator(model)
    pose = robot_base() @ model.fk(np.array(HOME))
    assert v.check(pose, 0).valid
    far = robot_base()
    far[:3, 3] += [5.0, 0.0, 0.0]
    v.set_robot_base(far)
    assert v.check(pose, DT_NS).reasons == ('out_of_workspace',)


def test_gripper_beyond_stroke_warns_but_stays_valid(model: RobotModel) -> None:
    verdicts = run(validator(model), smooth_path(model, 3), width=0.12)
    assert verdicts[2].reasons == (GRIPPER_RANGE,)
    assert verdicts[2].valid and verdicts[2].level == Level.WARN
    assert verdicts[2].metrics['gripper_width'] == 0.12


def test_rejected_frame_is_counted_invalid(model: RobotModel) -> None:
    v = validator(model)
    v.check(robot_base() @ model.fk(np.array(HOME)), 0)
    rejected = v.reject(DT_NS)
    assert (rejected.seq, rejected.valid, rejected.reasons) == (1, False, (BAD_POSE,))


def test_non_rigid_robot_base_is_rejected(model: RobotModel) -> None:
    with pytest.raises(GeometryError, match='orthonormal'):
        validator(model).set_robot_base(np.diag([2.0, 1.0, 1.0, 1.0]))


def test_episode_summary_survives_the_validity_topic_round_trip(model: RobotModel) -> None:
    poses = smooth_path(model, 60)
    for k in range(30, 60):
        poses[k][:3, 3] += [0.05, 0.0, 0.0]
    states = ['normal'] * 60
    states[10:12] = ['not_available'] * 2
    verdicts = run(validator(model), poses, states)
    received = [w for v in verdicts for w in verdicts_of(verdicts_to_array([v], 0))]
    summary = EpisodeSummary.of(received)
    assert summary.as_dict() == EpisodeSummary.of(verdicts).as_dict()
    assert summary.as_dict() == {
        'frames': 60, 'invalid_frames': 6,
        'reasons': {'acceleration_spike': 1, 'joint_velocity': 1, 'position_jump': 1,
                    'tracking_not_available': 5},
    }
