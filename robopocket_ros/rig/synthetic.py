"""Synthetic camera images of a printed marker, for tests and the simulator.

The marker lies on a sheet of white paper (its quiet zone) in the plane z = 0 of the marker
frame (robopocket_ros.rig.marker). Each output pixel is undistorted to its ray with the
camera model (pinhole or fisheye) and the ray is cut with the plane: the plane point is the
inverse of the homography ``[r1 r2 t]`` (from the plane to normalised image coordinates)
applied to the ray, so for an undistorted pinhole this is ``warpPerspective`` with
``K·[r1 r2 t]``. Pixels are rendered ``supersample``² times and averaged (anti-aliasing).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.rig.corners import undistort_pixels
from robopocket_ros.rig.errors import RigError
from robopocket_ros.rig.marker import MarkerSpec

PAPER = 235
"""Grey level of the paper and of the marker's white bits."""
INK = 25
"""Grey level of the marker's black."""
TEXELS_PER_BIT = 48


def look_at(eye: npt.ArrayLike, target: npt.ArrayLike,
            up: npt.ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """The pose (4×4) of an optical frame (x right, y down, z forward) at ``eye`` looking at
    ``target``, its image's up towards ``up``."""
    eye_v = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye_v
    norm = np.linalg.norm(forward)
    if norm < 1e-9:
        raise RigError('look_at: eye and target coincide')
    z = forward / norm
    x = np.cross(z, -np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise RigError('look_at: up is parallel to the line of sight')
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    pose[:3, 3] = eye_v
    return pose


def paper_texture(spec: MarkerSpec, margin: float = 0.25) -> tuple[npt.NDArray[np.uint8], float]:
    """The sheet as a grey image and its texels per metre: the marker centred, white paper
    ``margin`` × its side wide on every side."""
    modules = spec.aruco_dictionary().markerSize + 2
    side = modules * TEXELS_PER_BIT
    pad = round(side * margin)
    marker = spec.image(side)
    sheet = np.full((side + 2 * pad, side + 2 * pad), PAPER, dtype=np.uint8)
    sheet[pad:pad + side, pad:pad + side] = np.where(marker < 128, INK, PAPER)
    return sheet, side / spec.size_m


@functools.lru_cache(maxsize=4)
def _pixel_rays(camera: CameraModel, supersample: int) -> FloatArray:
    """Normalised image coordinates of every sub-pixel centre, rows first (read-only)."""
    s = supersample
    u, v = np.meshgrid((np.arange(camera.width * s) + 0.5) / s - 0.5,
                       (np.arange(camera.height * s) + 0.5) / s - 0.5)
    rays = undistort_pixels(camera, np.stack([u.ravel(), v.ravel()], axis=1))
    rays.setflags(write=False)
    return rays


def render_marker(spec: MarkerSpec, camera: CameraModel, marker_in_camera: npt.ArrayLike, *,
                  background: int = 100, margin: float = 0.25, supersample: int = 3,
                  blur_sigma_px: float = 0.0, noise_std: float = 0.0,
                  seed: int = 0) -> npt.NDArray[np.uint8]:
    """An RGB image (H, W, 3) of the marker sheet at ``marker_in_camera`` (the marker frame
    in the optical frame, 4×4), on a uniform ``background``, optionally blurred (Gaussian,
    sigma in pixels) and with Gaussian noise (grey levels)."""
    if supersample < 1:
        raise RigError(f'supersample must be at least 1, got {supersample}')
    pose = np.asarray(marker_in_camera, dtype=np.float64)
    sheet, texels_per_m = paper_texture(spec, margin)
    w, h, s = camera.width, camera.height, supersample
    rays = _pixel_rays(camera, s)
    plane = np.linalg.inv(np.column_stack([pose[:3, 0], pose[:3, 1], pose[:3, 3]]))
    x, y = rays[:, 0], rays[:, 1]
    hx, hy, hz = (plane[i, 0] * x + plane[i, 1] * y + plane[i, 2] for i in range(3))
    in_front = hz > 1e-12
    scale = np.where(in_front, 1.0 / np.where(in_front, hz, 1.0), 0.0)
    half = sheet.shape[0] / texels_per_m / 2.0
    cols = (hx * scale + half) * texels_per_m - 0.5
    rows = (half - hy * scale) * texels_per_m - 0.5
    cols[~in_front] = -10.0                      # outside the sheet: background
    fine = cv2.remap(sheet, cols.reshape(h * s, w * s).astype(np.float32),
                     rows.reshape(h * s, w * s).astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=int(background))
    grey = cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
    if blur_sigma_px > 0:
        grey = np.asarray(cv2.GaussianBlur(grey, (0, 0), blur_sigma_px), np.float64)
    if noise_std > 0:
        grey = grey + np.random.default_rng(seed).normal(0.0, noise_std, grey.shape)
    out = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(np.repeat(out[:, :, None], 3, axis=2))
