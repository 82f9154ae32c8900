"""Project world points into a phone's image and draw the foresight "coins"."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.observation import decode_jpeg, encode_jpeg
from robopocket_ros.domain.trajectory import Trajectory
from robopocket_ros.foresight.errors import ProjectionError
from robopocket_ros.geometry import invert, optical_in_tcp
from robopocket_ros.wire.topics import GRIPPER_STROKE_M

MIN_DEPTH_M = 1e-3
"""Points closer than this in front of the camera (or behind it) are not drawn."""


def camera_optical_pose(tcp_world: npt.ArrayLike, tcp_in_camera: npt.ArrayLike
                        ) -> npt.NDArray[np.float64]:
    """``<device>/camera_optical`` in world from the TCP pose in world and ``tcp_in_camera``
    (the TCP in the ARKit camera frame, as the phone's hello gives it):
    ``T_world_optical = T_world_tcp · inv(T_camera_tcp) · ARKIT_CAMERA_TO_OPTICAL``."""
    return np.asarray(tcp_world, dtype=np.float64) @ optical_in_tcp(tcp_in_camera)


def project_points(camera: CameraModel, world_optical: npt.ArrayLike, points: npt.ArrayLike
                   ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Pixels (N, 2) of world points (N, 3) seen by a camera whose optical frame is at
    ``world_optical`` (4×4), and which of them are visible (in front and inside the image).

    ``fisheye`` uses ``cv2.fisheye.projectPoints`` (equidistant, k1..k4); ``pinhole`` uses
    ``cv2.projectPoints`` (plumb_bob).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise ProjectionError('points to project must be finite')
    pose = np.asarray(world_optical, dtype=np.float64)
    cam = invert(pose)
    in_cam = pts @ cam[:3, :3].T + cam[:3, 3]
    if len(pts) == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool)
    rvec, _ = cv2.Rodrigues(cam[:3, :3])
    tvec = np.ascontiguousarray(cam[:3, 3].reshape(3, 1))
    rvec = np.ascontiguousarray(rvec)
    if camera.model == 'fisheye':
        pixels, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, camera.matrix,
                                              camera.distortion_array)
    else:
        pixels, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, camera.matrix,
                                      camera.distortion_array)
    uv = pixels.reshape(-1, 2).astype(np.float64)
    visible = (in_cam[:, 2] > MIN_DEPTH_M) & np.all(np.isfinite(uv), axis=1)
    visible &= (uv[:, 0] >= 0) & (uv[:, 0] < camera.width)
    visible &= (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    return uv, visible


def draw_foresight(rgb: npt.NDArray[np.uint8], pixels: npt.ArrayLike,
                   visible: npt.ArrayLike, widths: npt.ArrayLike,
                   max_width: float = GRIPPER_STROKE_M) -> npt.NDArray[np.uint8]:
    """A copy of ``rgb`` with the path (line) and a coin per visible waypoint, coloured red
    (gripper closed) to green (open)."""
    out = np.ascontiguousarray(rgb.copy())
    uv = np.asarray(pixels, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    w = np.asarray(widths, dtype=np.float64)
    radius = max(2, round(min(out.shape[:2]) / 80))
    points = [(round(u), round(v)) for u, v in uv]
    for i in range(len(points) - 1):
        if vis[i] and vis[i + 1]:
            cv2.line(out, points[i], points[i + 1], (255, 255, 255), max(1, radius // 2),
                     cv2.LINE_AA)
    for i, point in enumerate(points):
        if vis[i]:
            f = float(np.clip(w[i] / max_width, 0.0, 1.0))
            colour = (round(255 * (1 - f)), round(255 * f), 40)
            cv2.circle(out, point, radius, colour, -1, cv2.LINE_AA)
    return out


def render_overlay(jpeg: bytes, camera: CameraModel, world_optical: npt.ArrayLike,
                   trajectory: Trajectory, quality: int = 80) -> bytes:
    """The frame's JPEG with the foresight drawn in (intrinsics scaled to the image size)."""
    rgb = decode_jpeg(jpeg)
    cam = camera.resized(rgb.shape[1], rgb.shape[0])
    uv, visible = project_points(cam, world_optical, trajectory.poses[:, :3, 3])
    return encode_jpeg(draw_foresight(rgb, uv, visible, trajectory.widths), quality)
