"""msg_adapters.pose: 4×4 / pose7 ↔ Pose, PoseStamped, Transform."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import Point, Pose, Quaternion, Transform
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import finite, poses, quaternions, stamps

from robopocket_ros.geometry import GeometryError, matrix_from_pose7
from robopocket_ros.msg_adapters.pose import (
    pose7_to_msg,
    pose_stamped_to_msg,
    pose_to_msg,
    transform_from_msg,
    transform_to_msg,
)
from robopocket_ros.wire.decode import pose_matrix_of, pose_of

SETTINGS = settings(deadline=None, max_examples=60)


@SETTINGS
@given(poses())
def test_pose_round_trips(pose: np.ndarray) -> None:
    np.testing.assert_allclose(pose_matrix_of(pose_to_msg(pose)), pose, atol=1e-9)


@SETTINGS
@given(poses(), stamps, st.sampled_from(['world', 'robot_base', '']))
def test_pose_stamped_round_trips(pose: np.ndarray, stamp_ns: int, frame: str) -> None:
    back, stamp, frame_id = pose_of(pose_stamped_to_msg(pose, stamp_ns, frame))
    np.testing.assert_allclose(back, pose, atol=1e-9)
    assert (stamp, frame_id) == (stamp_ns, frame)


@SETTINGS
@given(poses())
def test_transform_round_trips(pose: np.ndarray) -> None:
    np.testing.assert_allclose(transform_from_msg(transform_to_msg(pose)), pose, atol=1e-9)


@SETTINGS
@given(st.tuples(finite, finite, finite), quaternions(), st.floats(1e-3, 1e3))
def test_pose7_is_normalised(xyz: tuple[float, float, float], q: np.ndarray,
                             scale: float) -> None:
    msg = pose7_to_msg([*xyz, *(q * scale)])
    o = msg.orientation
    np.testing.assert_allclose([o.x, o.y, o.z, o.w], q, atol=1e-12)
    assert (msg.position.x, msg.position.y, msg.position.z) == xyz
    np.testing.assert_allclose(pose_matrix_of(msg), matrix_from_pose7([*xyz, *q]), atol=1e-12)


def test_pose_message_fields_hold_position_and_xyzw() -> None:
    quarter_z = [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    msg = pose_to_msg(matrix_from_pose7([1.0, 2.0, 3.0, *quarter_z]))
    assert (msg.position.x, msg.position.y, msg.position.z) == (1.0, 2.0, 3.0)
    o = msg.orientation
    np.testing.assert_allclose([o.x, o.y, o.z, o.w], quarter_z, atol=1e-15)


def test_unnormalised_pose_message_is_normalised() -> None:
    msg = Pose(position=Point(x=1.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=2.0))
    np.testing.assert_array_equal(pose_matrix_of(msg)[:3, :3], np.eye(3))


@pytest.mark.parametrize(('q', 'match'), [
    ((0.0, 0.0, 0.0, 0.0), 'zero norm'),
    ((float('nan'), 0.0, 0.0, 1.0), 'non-finite'),
])
def test_bad_quaternion_in_message_rejected(q: tuple[float, ...], match: str) -> None:
    x, y, z, w = q
    with pytest.raises(GeometryError, match=match):
        pose_matrix_of(Pose(orientation=Quaternion(x=x, y=y, z=z, w=w)))
    with pytest.raises(GeometryError, match=match):
        transform_from_msg(Transform(rotation=Quaternion(x=x, y=y, z=z, w=w)))
    with pytest.raises(GeometryError, match=match):
        pose7_to_msg([0.0, 0.0, 0.0, *q])


def test_nan_position_rejected() -> None:
    with pytest.raises(GeometryError, match='position has non-finite'):
        pose_matrix_of(Pose(position=Point(x=float('nan'))))
    with pytest.raises(GeometryError, match='position has non-finite'):
        pose7_to_msg([float('nan'), 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


def test_non_rigid_or_batched_matrix_rejected() -> None:
    with pytest.raises(GeometryError, match='not orthonormal'):
        pose_to_msg(np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(GeometryError, match='must be 4×4'):
        pose_to_msg(np.stack([np.eye(4)] * 2))


def test_pose7_of_wrong_length_rejected() -> None:
    with pytest.raises(GeometryError, match=r'\[x, y, z, qx, qy, qz, qw\]'):
        pose7_to_msg([0.0, 0.0, 0.0, 1.0])
