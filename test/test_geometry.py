"""Frame conventions (docs/design.md, Frames), rotations and relative poses of
robopocket_ros.geometry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import finite, pose_batches, poses, quaternions

from robopocket_ros.geometry import (
    ARKIT_TO_WORLD,
    GeometryError,
    arkit_camera_to_world_optical,
    arkit_to_world,
    check_matrix,
    invert,
    matrix_from_pose7,
    matrix_from_rot6d,
    matrix_to_pose7,
    normalize_quaternion,
    pose9_from_matrix,
    pose9_to_matrix,
    quaternion_to_matrix,
    relative,
    rot6d_from_matrix,
    rotation_angle,
    rotation_to_quaternion,
    tcp_from_arkit_camera,
    world_to_arkit,
)

SETTINGS = settings(deadline=None, max_examples=60)


@SETTINGS
@given(poses())
def test_arkit_up_becomes_ros_z(pose_arkit: np.ndarray) -> None:
    world = arkit_to_world(pose_arkit)
    np.testing.assert_allclose(world[2, 3], pose_arkit[1, 3], atol=1e-12)
    # Every frame's ARKit-up direction (world +y) is ROS world +z.
    up_in_frame = pose_arkit[:3, :3].T @ np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(world[:3, :3] @ up_in_frame, [0.0, 0.0, 1.0], atol=1e-9)


def test_arkit_axes_map_to_ros_axes() -> None:
    c = ARKIT_TO_WORLD[:3, :3]
    np.testing.assert_array_equal(c @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])    # up
    np.testing.assert_array_equal(c @ [0.0, 0.0, -1.0], [1.0, 0.0, 0.0])   # forward
    np.testing.assert_array_equal(c @ [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0])   # left
    assert np.linalg.det(c) == pytest.approx(1.0)


@SETTINGS
@given(poses())
def test_camera_looking_along_arkit_minus_z_looks_along_optical_plus_z(
    camera_arkit: np.ndarray,
) -> None:
    optical = arkit_camera_to_world_optical(camera_arkit)
    view_dir_arkit = camera_arkit[:3, :3] @ np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(optical[:3, 2], ARKIT_TO_WORLD[:3, :3] @ view_dir_arkit,
                               atol=1e-9)
    # Image "down" (optical +y) is the camera's ARKit -y; the origin does not move.
    down_arkit = camera_arkit[:3, :3] @ np.array([0.0, -1.0, 0.0])
    np.testing.assert_allclose(optical[:3, 1], ARKIT_TO_WORLD[:3, :3] @ down_arkit, atol=1e-9)
    np.testing.assert_allclose(optical[:3, 3], arkit_to_world(camera_arkit)[:3, 3], atol=1e-9)


def test_identity_arkit_camera_looks_along_ros_x() -> None:
    optical = arkit_camera_to_world_optical(np.eye(4))
    np.testing.assert_array_equal(optical[:3, 2], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(optical[:3, 1], [0.0, 0.0, -1.0])


def test_tcp_in_front_of_camera_lands_forward_in_ros_world() -> None:
    tcp_in_camera = np.eye(4)
    tcp_in_camera[:3, 3] = [0.0, 0.0, -0.1]        # 10 cm in front of the ARKit camera
    tcp = tcp_from_arkit_camera(np.eye(4), tcp_in_camera)
    np.testing.assert_allclose(tcp[:3, 3], [0.1, 0.0, 0.0], atol=1e-15)


@SETTINGS
@given(pose_batches())
def test_world_to_arkit_inverts_arkit_to_world(batch: np.ndarray) -> None:
    np.testing.assert_allclose(world_to_arkit(arkit_to_world(batch)), batch, atol=1e-12)


@SETTINGS
@given(poses())
def test_rot6d_round_trips(pose: np.ndarray) -> None:
    rot = pose[:3, :3]
    r6 = rot6d_from_matrix(rot)
    assert r6.shape == (6,)
    np.testing.assert_allclose(matrix_from_rot6d(r6), rot, atol=1e-9)


@SETTINGS
@given(poses(), st.floats(min_value=0.01, max_value=100.0), st.floats(0.01, 100.0))
def test_rot6d_accepts_any_column_scale(pose: np.ndarray, a: float, b: float) -> None:
    r6 = rot6d_from_matrix(pose[:3, :3]) * np.repeat([a, b], 3)
    np.testing.assert_allclose(matrix_from_rot6d(r6), pose[:3, :3], atol=1e-9)


@pytest.mark.parametrize('r6', [np.zeros(6), [1.0, 0, 0, 2.0, 0, 0], [np.nan, 0, 0, 0, 1, 0]])
def test_degenerate_rot6d_rejected(r6: list[float]) -> None:
    with pytest.raises(GeometryError, match='degenerate'):
        matrix_from_rot6d(r6)


@SETTINGS
@given(pose_batches())
def test_pose9_round_trips(batch: np.ndarray) -> None:
    p9 = pose9_from_matrix(batch)
    assert p9.shape == (len(batch), 9)
    np.testing.assert_allclose(pose9_to_matrix(p9), batch, atol=1e-9)


@SETTINGS
@given(poses(), poses())
def test_relative_pose_recovers_offset(reference: np.ndarray, offset: np.ndarray) -> None:
    np.testing.assert_allclose(relative(reference, reference @ offset), offset, atol=1e-9)
    np.testing.assert_allclose(invert(reference) @ reference, np.eye(4), atol=1e-9)


@SETTINGS
@given(poses(), pose_batches())
def test_relative_is_batched(reference: np.ndarray, batch: np.ndarray) -> None:
    rel = relative(reference, batch)
    for i, pose in enumerate(batch):
        np.testing.assert_allclose(rel[i], invert(reference) @ pose, atol=1e-12)


@SETTINGS
@given(poses())
def test_pose7_round_trips_with_nonnegative_w(pose: np.ndarray) -> None:
    p7 = matrix_to_pose7(pose)
    assert p7[6] >= 0.0
    assert np.linalg.norm(p7[3:]) == pytest.approx(1.0)
    np.testing.assert_allclose(matrix_from_pose7(p7), pose, atol=1e-9)


@SETTINGS
@given(quaternions())
def test_quaternion_matrix_round_trips_up_to_sign(q: np.ndarray) -> None:
    back = rotation_to_quaternion(quaternion_to_matrix(q))
    assert back[3] >= 0.0
    sign = 1.0 if float(np.dot(back, q)) >= 0 else -1.0
    np.testing.assert_allclose(back, sign * q, atol=1e-9)


@SETTINGS
@given(quaternions(), st.floats(min_value=1e-3, max_value=1e3), st.tuples(finite, finite, finite))
def test_non_unit_quaternion_is_normalised(q: np.ndarray, scale: float, xyz: tuple) -> None:
    np.testing.assert_allclose(matrix_from_pose7([*xyz, *(q * scale)]),
                               matrix_from_pose7([*xyz, *q]), atol=1e-9)
    np.testing.assert_allclose(normalize_quaternion(q * scale), q, atol=1e-12)


@pytest.mark.parametrize('quat', [[0.0, 0.0, 0.0, 0.0], [1e-9, 0.0, 0.0, 0.0]])
def test_zero_norm_quaternion_rejected(quat: list[float]) -> None:
    with pytest.raises(GeometryError, match='zero norm'):
        matrix_from_pose7([0.0, 0.0, 0.0, *quat])


@pytest.mark.parametrize('quat', [[np.nan, 0.0, 0.0, 1.0], [0.0, np.inf, 0.0, 1.0]])
def test_non_finite_quaternion_rejected(quat: list[float]) -> None:
    with pytest.raises(GeometryError, match='non-finite'):
        normalize_quaternion(quat)


def test_non_finite_position_rejected() -> None:
    with pytest.raises(GeometryError, match='position has non-finite'):
        matrix_from_pose7([np.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


def test_non_rigid_matrix_rejected() -> None:
    skewed = np.eye(4)
    skewed[0, 1] = 0.5
    with pytest.raises(GeometryError, match='not orthonormal'):
        check_matrix(skewed)
    mirrored = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(GeometryError, match='not orthonormal'):
        check_matrix(mirrored)


def test_rotation_angle_of_quarter_turn() -> None:
    quarter = quaternion_to_matrix([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    assert float(rotation_angle(np.eye(3), quarter)) == pytest.approx(np.pi / 2)
