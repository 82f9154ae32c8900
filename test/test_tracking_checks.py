"""Tracking-quality checks on constructed pose streams: exact frames flagged."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robopocket_ros.domain.verdict import Level
from robopocket_ros.tracking import (
    ACCELERATION_SPIKE,
    ANGULAR_JUMP,
    LOW_FEATURES,
    POSITION_JUMP,
    SPEED,
    STAMP_GAP,
    STAMP_ORDER,
    Latch,
    TrackingChecker,
    TrackingConfig,
    TrackingConfigError,
    TrackingError,
    rotation_vector,
)

DT_NS = 16_666_667  # 60 Hz


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def smooth_pose(k: int) -> np.ndarray:
    """A hand-like motion: 0.1 m circle at 0.5 Hz (0.31 m/s), slow yaw."""
    t = k * DT_NS * 1e-9
    pose = np.eye(4)
    pose[:3, :3] = rot_z(0.3 * math.sin(2 * math.pi * 0.25 * t))
    pose[:3, 3] = [0.5 + 0.1 * math.cos(math.pi * t), 0.1 * math.sin(math.pi * t), 0.2]
    return pose


def run(poses: list[np.ndarray], stamps: list[int] | None = None,
        states: list[str] | None = None, features: list[int] | None = None,
        config: TrackingConfig | None = None) -> list[tuple[str, ...]]:
    checker = TrackingChecker(config)
    out = []
    for k, pose in enumerate(poses):
        result = checker.check(pose, stamps[k] if stamps else k * DT_NS,
                               states[k] if states else 'normal',
                               features[k] if features else 300)
        out.append(result.reasons)
    return out


def flagged(reasons: list[tuple[str, ...]], reason: str | None = None) -> list[int]:
    return [k for k, r in enumerate(reasons) if (r if reason is None else reason in r)]


def test_smooth_motion_is_never_flagged() -> None:
    assert flagged(run([smooth_pose(k) for k in range(240)])) == []


def test_five_cm_teleport_is_a_position_jump_at_exactly_its_frame() -> None:
    poses = [smooth_pose(k) for k in range(120)]
    for k in range(60, 120):
        poses[k][:3, 3] += [0.05, 0.0, 0.0]
    reasons = run(poses)
    assert flagged(reasons) == [60]
    assert POSITION_JUMP in reasons[60] and ACCELERATION_SPIKE in reasons[60]


def test_one_frame_outlier_is_flagged_going_out_and_coming_back() -> None:
    poses = [smooth_pose(k) for k in range(60)]
    poses[30][:3, 3] += [0.0, 0.0, 0.03]
    assert flagged(run(poses), POSITION_JUMP) == [30, 31]


def test_acceleration_spike_above_15_m_s2_without_a_position_jump() -> None:
    # Constant velocity, then one frame displaced 6 mm: 0.006 / dt² = 21.6 m/s² > 15.
    poses = []
    for k in range(40):
        pose = np.eye(4)
        pose[:3, 3] = [0.3 * k * DT_NS * 1e-9, 0.0, 0.0]
        poses.append(pose)
    for k in range(20, 40):
        poses[k][:3, 3] += [0.006, 0.0, 0.0]
    reasons = run(poses)
    assert flagged(reasons) == [20]
    assert reasons[20] == (ACCELERATION_SPIKE,)


def test_angular_velocity_jump_flagged_at_its_frame() -> None:
    poses = [smooth_pose(k) for k in range(60)]
    for k in range(30, 60):
        poses[k][:3, :3] = rot_z(0.3) @ poses[k][:3, :3]  # a 17° snap of the orientation
    reasons = run(poses)
    assert flagged(reasons) == [30]
    assert reasons[30] == (ANGULAR_JUMP,)


def test_tracking_limited_flagged_while_limited_and_held_three_frames() -> None:
    states = ['normal'] * 60
    for k in range(20, 30):
        states[k] = 'limited_excessive_motion'
    reasons = run([smooth_pose(k) for k in range(60)], states=states)
    assert flagged(reasons) == list(range(20, 33))
    assert all(r == ('tracking_limited_excessive_motion',) for r in reasons[20:33])


def test_tracking_not_available_flagged_with_its_state() -> None:
    states = ['normal'] * 10 + ['not_available'] * 5 + ['normal'] * 10
    reasons = run([smooth_pose(k) for k in range(25)], states=states,
                  config=TrackingConfig(tracking_hold_frames=0))
    assert flagged(reasons) == list(range(10, 15))
    assert reasons[10] == ('tracking_not_available',)


def test_one_low_feature_frame_is_not_flagged_but_a_run_is_until_recovered() -> None:
    features = [300] * 60
    features[10] = 5                      # one noisy frame: debounced away
    for k in range(30, 40):
        features[k] = 10                  # a real drop: flagged from its 2nd frame
    features[40] = 40                     # above min (30) but below clear (45): still flagged
    reasons = run([smooth_pose(k) for k in range(60)], features=features)
    assert flagged(reasons, LOW_FEATURES) == list(range(31, 41))


def test_speed_limit_flagged_after_two_fast_frames_until_below_clear_ratio() -> None:
    speeds = [1.0] * 10 + [3.0] * 10 + [2.2] * 5 + [1.0] * 10  # limit 2.5, clear at 2.0
    poses, x = [], 0.0
    for speed in speeds:
        x += speed * DT_NS * 1e-9
        pose = np.eye(4)
        pose[:3, 3] = [x, 0.0, 0.0]
        poses.append(pose)
    config = TrackingConfig(max_acceleration=1e6, max_position_jump_m=1.0)
    assert flagged(run(poses, config=config), SPEED) == list(range(11, 25))


def test_stamp_gap_warns_and_counts_dropped_frames() -> None:
    stamps = [k * DT_NS for k in range(30)]
    stamps = stamps[:15] + [s + 9 * DT_NS for s in stamps[15:]]  # 9 frames missing
    checker = TrackingChecker()
    results = [checker.check(smooth_pose(k), s) for k, s in enumerate(stamps)]
    assert [k for k, r in enumerate(results) if r.reasons] == [15]
    assert results[15].reasons == (STAMP_GAP,)
    assert results[15].level == Level.WARN and results[15].valid
    assert results[15].metrics['dropped_frames'] == 9.0


def test_repeated_stamp_is_an_error_and_does_not_disturb_the_stream() -> None:
    stamps = [k * DT_NS for k in range(20)]
    poses = [smooth_pose(k) for k in range(20)]
    stamps.insert(10, stamps[9])
    poses.insert(10, poses[9])
    reasons = run(poses, stamps=stamps)
    assert flagged(reasons) == [10]
    assert reasons[10] == (STAMP_ORDER,)


def test_unknown_tracking_state_is_rejected_with_the_known_ones() -> None:
    with pytest.raises(TrackingError, match='limited_relocalizing'):
        TrackingChecker().check(np.eye(4), 0, 'lost')


def test_config_rejects_clear_threshold_below_flag_threshold() -> None:
    with pytest.raises(TrackingConfigError, match='features_clear'):
        TrackingConfig(min_features=50, features_clear=40)


def test_latch_holds_and_debounces() -> None:
    latch = Latch(enter=2, hold=1)
    pattern = [True, False, True, True, False, False, False]
    assert [latch.update(b, not b) for b in pattern] == [
        False, False, False, True, True, False, False]


def test_rotation_vector_matches_axis_angle_including_near_pi() -> None:
    for angle in (1e-8, 0.3, 2.0, math.pi - 1e-4):
        axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
        np.testing.assert_allclose(rotation_vector(rot), axis * angle, atol=1e-6)
