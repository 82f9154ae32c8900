"""msg_adapters.trajectory: Trajectory ↔ Path, ForesightMeta ↔ String, the marker "coins"."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Path
from std_msgs.msg import String
from strategies import pose_batches
from visualization_msgs.msg import Marker

from robopocket_ros.domain.trajectory import ForesightMeta, Trajectory
from robopocket_ros.geometry import GeometryError
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.time import from_time_msg
from robopocket_ros.msg_adapters.trajectory import (
    COIN_DIAMETER,
    foresight_meta_from_msg,
    foresight_meta_to_msg,
    foresight_path_from_msg,
    trajectory_from_path,
    trajectory_to_markers,
    trajectory_to_path,
)

SETTINGS = settings(deadline=None, max_examples=40)
widths = st.floats(min_value=0.0, max_value=0.085)


@st.composite
def trajectories(draw: st.DrawFn, min_size: int = 1) -> Trajectory:
    poses = draw(pose_batches(min_size=min_size))
    return Trajectory(
        poses=poses, widths=np.array(draw(st.lists(widths, min_size=len(poses),
                                                   max_size=len(poses)))),
        dt=draw(st.floats(min_value=1e-3, max_value=1.0)),
        start_stamp_ns=draw(st.integers(0, 10**18)),
        frame_id=draw(st.sampled_from(['world', 'robot_base'])))


@SETTINGS
@given(trajectories())
def test_path_stamps_each_waypoint_at_its_target_time(traj: Trajectory) -> None:
    path = trajectory_to_path(traj)
    assert path.header.frame_id == traj.frame_id
    assert from_time_msg(path.header.stamp) == traj.start_stamp_ns
    assert [from_time_msg(p.header.stamp) for p in path.poses] == traj.stamps_ns().tolist()
    assert {p.header.frame_id for p in path.poses} == {traj.frame_id}


@SETTINGS
@given(trajectories(min_size=2))
def test_trajectory_round_trips_through_path(traj: Trajectory) -> None:
    back = trajectory_from_path(trajectory_to_path(traj), traj.widths)
    np.testing.assert_allclose(back.poses, traj.poses, atol=1e-9)
    np.testing.assert_array_equal(back.widths, traj.widths)
    assert back.dt == pytest.approx(traj.dt, abs=1e-9)
    assert (back.start_stamp_ns, back.frame_id) == (traj.start_stamp_ns, traj.frame_id)
    np.testing.assert_allclose(back.stamps_ns(), traj.stamps_ns(), atol=1)


@SETTINGS
@given(trajectories(), st.floats(min_value=1e-3, max_value=1.0))
def test_one_pose_path_takes_dt_from_the_caller(traj: Trajectory, dt: float) -> None:
    path = trajectory_to_path(traj)
    path.poses = path.poses[:1]
    back = trajectory_from_path(path, traj.widths[:1], dt=dt)
    assert back.dt == dt and len(back) == 1


@SETTINGS
@given(trajectories(), st.integers(0, 10**18))
def test_foresight_path_half_is_keyed_by_the_header_stamp(traj: Trajectory, key: int) -> None:
    half = foresight_path_from_msg(trajectory_to_path(traj, stamp_ns=key))
    assert (half.stamp_ns, half.frame_id, len(half)) == (key, traj.frame_id, len(traj))
    np.testing.assert_allclose(half.poses, traj.poses, atol=1e-9)
    assert half.stamps_ns.tolist() == traj.stamps_ns().tolist()


def test_foresight_meta_recorded_with_a_frame_seq_still_reads() -> None:
    meta = foresight_meta_from_msg(String(data=(
        '{"query": 1, "frame_seq": 4, "model_version": null, "widths": [], "dt": 0.1, '
        '"exec_horizon": 8, "server_latency_ms": 1.0, "stamp_ns": 7, "extra": {}}')))
    assert (meta.query, meta.stamp_ns) == (1, 7)


def test_one_pose_path_without_dt_rejected() -> None:
    traj = Trajectory(poses=np.eye(4)[None], widths=np.array([0.0]), dt=0.1)
    with pytest.raises(AdapterError, match='pass dt'):
        trajectory_from_path(trajectory_to_path(traj), [0.0])


def _path(stamps: list[int]) -> Path:
    traj = Trajectory(poses=np.stack([np.eye(4)] * len(stamps)),
                      widths=np.zeros(len(stamps)), dt=0.1)
    path = trajectory_to_path(traj)
    for pose, stamp in zip(path.poses, stamps, strict=True):
        pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(stamp, 10**9)
    return path


def test_unevenly_stamped_path_rejected() -> None:
    with pytest.raises(AdapterError, match='not evenly spaced'):
        trajectory_from_path(_path([0, 100_000_000, 300_000_000]), [0.0] * 3)


def test_path_going_back_in_time_rejected() -> None:
    with pytest.raises(AdapterError, match='must increase'):
        trajectory_from_path(_path([200_000_000, 100_000_000]), [0.0] * 2)


def test_dt_disagreeing_with_stamps_rejected() -> None:
    with pytest.raises(AdapterError, match='disagrees'):
        trajectory_from_path(_path([0, 100_000_000]), [0.0] * 2, dt=0.2)


def test_pose_in_another_frame_rejected() -> None:
    path = _path([0, 100_000_000])
    path.poses[1].header.frame_id = 'robot_base'
    with pytest.raises(AdapterError, match="pose 1 is in 'robot_base'"):
        trajectory_from_path(path, [0.0] * 2)


def test_empty_path_rejected() -> None:
    with pytest.raises(AdapterError, match='no poses'):
        trajectory_from_path(Path(), [])


def test_widths_must_match_poses() -> None:
    with pytest.raises(GeometryError, match='widths of shape'):
        trajectory_from_path(_path([0, 100_000_000]), [0.0])


@SETTINGS
@given(st.builds(
    ForesightMeta, query=st.integers(0, 10**6), stamp_ns=st.integers(0, 2**62),
    model_version=st.none() | st.text(max_size=12), widths=st.lists(widths, max_size=16),
    dt=st.floats(1e-3, 1.0), exec_horizon=st.integers(1, 16),
    server_latency_ms=st.floats(0.0, 1e4),
    extra=st.dictionaries(st.text(max_size=6), st.integers(), max_size=3)))
def test_foresight_meta_round_trips(meta: ForesightMeta) -> None:
    assert foresight_meta_from_msg(foresight_meta_to_msg(meta)) == meta


@pytest.mark.parametrize(('text', 'match'), [
    ('{"query": 1}', 'missing'),
    ('[1, 2]', 'malformed'),
    ('not json', 'malformed'),
    ('{"query": 1, "stamp_ns": 2, "model_version": null, "widths": [], "dt": 0.1, '
     '"exec_horizon": 8, "server_latency_ms": 1.0, "colour": "red"}', 'colour'),
    ('{"query": 1, "stamp_ns": "2", "model_version": null, "widths": [], "dt": 0.1, '
     '"exec_horizon": 8, "server_latency_ms": 1.0}', 'stamp_ns must be an integer'),
])
def test_malformed_foresight_meta_rejected(text: str, match: str) -> None:
    with pytest.raises(AdapterError, match=match):
        foresight_meta_from_msg(String(data=text))


def test_markers_delete_all_then_one_coin_per_waypoint_and_a_line() -> None:
    poses = np.stack([np.eye(4)] * 3)
    poses[:, 0, 3] = [0.0, 0.1, 0.2]
    traj = Trajectory(poses=poses, widths=np.array([0.0, 0.0425, 0.085]), dt=0.1)
    markers = trajectory_to_markers(traj, 'pocket/foresight', 7_000_000_123).markers
    assert [m.action for m in markers] == [Marker.DELETEALL] + [Marker.ADD] * 4
    assert [m.type for m in markers[1:]] == [Marker.SPHERE] * 3 + [Marker.LINE_STRIP]
    assert [m.id for m in markers[1:]] == [0, 1, 2, 3]
    assert {m.ns for m in markers} == {'pocket/foresight'}
    assert {m.header.frame_id for m in markers} == {'world'}
    assert {from_time_msg(m.header.stamp) for m in markers} == {7_000_000_123}
    coins = markers[1:4]
    assert [c.pose.position.x for c in coins] == [0.0, 0.1, 0.2]
    assert coins[0].scale.x == COIN_DIAMETER
    closed, half, opened = (c.color for c in coins)
    assert (closed.r, closed.g) == pytest.approx((0.9, 0.2))
    assert (half.r, half.g) == pytest.approx((0.55, 0.5))
    assert (opened.r, opened.g) == pytest.approx((0.2, 0.8))
    assert [p.x for p in markers[4].points] == [0.0, 0.1, 0.2]


def test_single_waypoint_has_no_line_strip() -> None:
    traj = Trajectory(poses=np.eye(4)[None], widths=np.array([0.2]), dt=0.1)
    markers = trajectory_to_markers(traj, 'f', 0).markers
    assert [m.type for m in markers[1:]] == [Marker.SPHERE]
    assert markers[1].color.g == pytest.approx(0.8)      # wider than max_width: fully open
