"""Rendered images put the objects where the camera model projects them."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from robopocket_ros.domain.observation import decode_jpeg
from robopocket_ros.geometry import tcp_from_arkit_camera
from robopocket_ros.sim import (
    DEFAULT_CAMERA,
    CameraMount,
    Renderer,
    World,
    sim_frame,
    top_down_pose,
)
from robopocket_ros.sim.render import BLOCK_COLORS

LIGHT = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])


def _project(world_points: np.ndarray, camera_in_world: np.ndarray) -> np.ndarray:
    """Pixels of world points through cv2.fisheye with the camera's extrinsics."""
    to_cam = np.linalg.inv(camera_in_world)
    rvec, _ = cv2.Rodrigues(to_cam[:3, :3])
    pix, _ = cv2.fisheye.projectPoints(world_points.reshape(1, -1, 3), rvec, to_cam[:3, 3],
                                       DEFAULT_CAMERA.matrix, DEFAULT_CAMERA.distortion_array)
    return pix.reshape(-1, 2)


@pytest.mark.parametrize('block', [0, 1, 2])
def test_block_top_face_is_drawn_where_the_fisheye_model_projects_it(block: int) -> None:
    world = World.from_seed(11)
    x, y, _ = world.state.blocks[block]
    world.teleport(tcp=top_down_pose([x + 0.02, y - 0.03, 0.12], yaw=0.3))
    renderer = Renderer()
    image = renderer.render(world.state)
    camera = CameraMount().optical_pose(world.state.tcp)
    half = 0.02
    top = np.array([[x + dx, y + dy, 0.04] for dx in (-half, half) for dy in (-half, half)])
    centre = _project(np.array([[x, y, 0.04]]), camera)[0]
    corners = _project(top, camera)
    shade = 0.6 + 0.4 * LIGHT[2]
    colour = [int(c * shade) for c in BLOCK_COLORS[block]]
    u, v = np.round(centre).astype(int)
    assert image[v, u].tolist() == colour
    rows, cols = np.nonzero(np.all(image == colour, axis=-1))
    assert cols.mean() == pytest.approx(centre[0], abs=1.5)
    assert rows.mean() == pytest.approx(centre[1], abs=1.5)
    assert cols.min() == pytest.approx(corners[:, 0].min(), abs=1.5)
    assert cols.max() == pytest.approx(corners[:, 0].max(), abs=1.5)
    assert rows.min() == pytest.approx(corners[:, 1].min(), abs=1.5)
    assert rows.max() == pytest.approx(corners[:, 1].max(), abs=1.5)


def test_image_has_the_camera_size_and_survives_jpeg() -> None:
    world = World.from_seed(0)
    frame = sim_frame(world.state, Renderer())
    assert frame.jpeg is not None
    rgb = decode_jpeg(frame.jpeg)
    assert rgb.shape == (480, 640, 3)
    assert frame.extras['sim_state'].shape == (29,)


def test_camera_pose_for_the_phone_maps_back_to_the_tcp_through_the_bridge_formula() -> None:
    mount = CameraMount()
    tcp = top_down_pose([0.1, -0.2, 0.15], yaw=0.7)
    back = tcp_from_arkit_camera(mount.arkit_camera_pose(tcp), mount.tcp_in_arkit_camera())
    assert back == pytest.approx(tcp, abs=1e-12)


def test_a_camera_looking_away_from_the_table_sees_only_background_and_fingers() -> None:
    world = World.from_seed(0)
    up = np.eye(4)                              # TCP z (camera forward) pointing up
    up[:3, 3] = (0.0, 0.0, 0.3)
    world.teleport(tcp=up)
    image = Renderer().render(world.state)
    background = np.all(image == (64, 64, 64), axis=-1)
    assert 0.9 < background.mean() < 1.0
    # Fingers are grey (R == G); the table, boxes and blocks are not.
    assert np.all(image[..., 0] == image[..., 1])
