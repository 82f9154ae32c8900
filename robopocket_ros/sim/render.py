"""Camera images of the simulated scene, seen from the gripper-mounted camera.

The camera is rigidly mounted on the gripper (:class:`CameraMount`), as on the handheld rig,
and uses the same :class:`~robopocket_ros.domain.camera.CameraModel` the simulated phone announces
in ``hello`` (and the bridge publishes as CameraInfo): ``fisheye`` is OpenCV's equidistant
model. Objects are convex polygons (table, box floors and walls, block faces, fingers),
clipped at a near plane, their edges subdivided so that fisheye curvature shows, projected
with ``cv2.fisheye.projectPoints`` and filled back to front (painter's algorithm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.geometry import ARKIT_CAMERA_TO_OPTICAL, invert, world_to_arkit
from robopocket_ros.sim.world import N_BLOCKS, FloatArray, SceneState, TaskGeometry

DEFAULT_CAMERA = CameraModel(model='fisheye', width=640, height=480, fx=280.0, fy=280.0,
                             cx=320.0, cy=240.0, distortion=(0.05, -0.02, 0.0, 0.0))
"""A wide (about 150° diagonal) fisheye, 640×480, like a GoPro-style gripper camera."""

BLOCK_COLORS: tuple[tuple[int, int, int], ...] = ((220, 40, 40), (40, 180, 60), (40, 80, 220))
"""RGB of the red, green and blue blocks; their boxes are lighter shades of the same hue."""
TABLE_COLOR = (196, 176, 146)
BACKGROUND_COLOR = (64, 64, 64)
FINGER_COLOR = (90, 90, 96)
_LIGHT = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
_NEAR = 0.01
_SHIFT = 3   # fillPoly sub-pixel bits


def _default_mount() -> FloatArray:
    tilt = 0.25
    c, s = math.cos(tilt), math.sin(tilt)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    pose[:3, 3] = (0.0, 0.06, -0.15)
    return pose


@dataclass(frozen=True, eq=False)
class CameraMount:
    """Pose of the camera's optical frame (x right, y down, z forward) in the TCP frame.

    The default sits 15 cm behind the fingertips along the approach axis, 6 cm to the side,
    tilted 0.25 rad towards the fingers.
    """

    optical_in_tcp: FloatArray = field(default_factory=_default_mount)

    def optical_pose(self, tcp: FloatArray) -> FloatArray:
        """The camera's optical frame in world, for a TCP pose in world."""
        return np.asarray(tcp, dtype=np.float64) @ self.optical_in_tcp

    def tcp_in_arkit_camera(self) -> FloatArray:
        """The TCP pose in the ARKit camera frame: the ``tcp_in_camera`` of ``hello``."""
        return ARKIT_CAMERA_TO_OPTICAL @ invert(self.optical_in_tcp)

    def arkit_camera_pose(self, tcp: FloatArray) -> FloatArray:
        """The ARKit camera pose in ARKit world (a frame's ``camera_pose``) for a TCP pose."""
        return world_to_arkit(self.optical_pose(tcp) @ ARKIT_CAMERA_TO_OPTICAL)


def project_points(camera: CameraModel, points_optical: FloatArray) -> FloatArray:
    """Pixel coordinates (N, 2) of points (N, 3) in the optical frame (z > 0 in front)."""
    pts = np.ascontiguousarray(points_optical, dtype=np.float64).reshape(1, -1, 3)
    if pts.shape[1] == 0:
        return np.zeros((0, 2))
    zero = np.zeros(3)
    if camera.model == 'fisheye':
        pix, _ = cv2.fisheye.projectPoints(pts, zero, zero, camera.matrix,
                                           camera.distortion_array)
    else:
        pix, _ = cv2.projectPoints(pts, zero, zero, camera.matrix, camera.distortion_array)
    return np.asarray(pix, dtype=np.float64).reshape(-1, 2)


_CUBE_FACES = np.array([(1, 3, 7, 5), (0, 4, 6, 2), (2, 6, 7, 3), (0, 1, 5, 4), (4, 5, 7, 6),
                        (0, 2, 3, 1)])
_CUBE_NORMALS = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)],
                         dtype=np.float64)
_CUBE_SIGNS = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], float) * 2 - 1
"""Corner i of a cuboid: bit 0 of i picks +x, bit 1 +y, bit 2 +z."""
_FLOOR_DEPTH = 1e6


def _shade(colors: FloatArray, normals: FloatArray) -> FloatArray:
    """Colours lit by a fixed light: 60 % ambient + 40 % by the face's angle to the light."""
    return np.asarray(colors * (0.6 + 0.4 * np.abs(normals @ _LIGHT))[:, None], np.float64)


def _lighter(color: tuple[int, int, int], amount: float) -> FloatArray:
    c = np.asarray(color, dtype=np.float64)
    return c + (255.0 - c) * amount


class _Polygons:
    """Quads (P, 4, 3) in world with an RGB colour and a sort depth each."""

    def __init__(self) -> None:
        self.quads: list[FloatArray] = []
        self.colors: list[FloatArray] = []
        self.depths: list[FloatArray] = []

    def add(self, quads: FloatArray, colors: FloatArray, depths: FloatArray) -> None:
        self.quads.append(quads)
        self.colors.append(np.broadcast_to(colors, (quads.shape[0], 3)))
        self.depths.append(np.broadcast_to(depths, (quads.shape[0],)))

    def add_cuboid(self, center: FloatArray, rotation: FloatArray, half: FloatArray,
                   color: tuple[int, int, int], cam_pos: FloatArray) -> None:
        corners = center + (_CUBE_SIGNS * half) @ rotation.T
        quads = corners[_CUBE_FACES]
        normals = _CUBE_NORMALS @ rotation.T
        centres = quads.mean(axis=1)
        facing = np.einsum('ij,ij->i', normals, cam_pos - centres) > 0
        self.add(quads[facing], _shade(np.asarray(color, float)[None], normals[facing]),
                 np.linalg.norm(centres[facing] - cam_pos, axis=1))


class Renderer:
    """Renders RGB images of scenes for one camera model and mount."""

    def __init__(self, camera: CameraModel = DEFAULT_CAMERA,
                 mount: CameraMount | None = None,
                 geometry: TaskGeometry | None = None) -> None:
        self.camera = camera
        self.mount = mount or CameraMount()
        self.geometry = geometry or TaskGeometry()
        geo = self.geometry
        half = geo.table_size / 2
        self._table = np.array([[[-half, -half, 0.0], [half, -half, 0.0],
                                 [half, half, 0.0], [-half, half, 0.0]]])
        bh = geo.box_size / 2
        self._floor = np.array([[-bh, -bh, 1e-4], [bh, -bh, 1e-4], [bh, bh, 1e-4],
                                [-bh, bh, 1e-4]])
        r = bh - geo.box_wall / 2
        walls, normals = [], []
        for k in range(4):
            ang = k * math.pi / 2
            n = np.array([math.cos(ang), math.sin(ang), 0.0])
            t = np.array([-n[1], n[0], 0.0])
            mid = n * r
            up = np.array([0.0, 0.0, geo.box_height])
            walls.append([mid - t * bh, mid + t * bh, mid + t * bh + up, mid - t * bh + up])
            normals.append(n)
        self._walls = np.array(walls)
        self._wall_normals = np.array(normals)
        self._background = np.empty((camera.height, camera.width, 3), dtype=np.uint8)
        self._background[:, :] = np.asarray(BACKGROUND_COLOR, dtype=np.uint8)

    def render(self, scene: SceneState) -> npt.NDArray[np.uint8]:
        """The RGB (height, width, 3) uint8 image the gripper camera sees."""
        cam_pose = self.mount.optical_pose(scene.tcp)
        world_to_cam = invert(cam_pose)
        polys = self._polygons(scene, cam_pose[:3, 3])
        quads = np.concatenate(polys.quads)
        colors = np.concatenate(polys.colors).astype(np.int32)
        order = np.argsort(-np.concatenate(polys.depths), kind='stable')
        cam = quads @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
        image = self._background.copy()
        outlines: list[FloatArray] = []
        kept: list[int] = []
        for i in order:
            q = cam[i]
            if (q[:, 2] < _NEAR).any():
                q = _clip_near(q)
                if q.shape[0] < 3:
                    continue
            outlines.append(_subdivide(q))
            kept.append(int(i))
        if not outlines:
            return image
        pix = project_points(self.camera, np.concatenate(outlines))
        pix = np.clip(np.round(pix * (1 << _SHIFT)), -1e7, 1e7).astype(np.int32)
        start = 0
        for i, outline in zip(kept, outlines, strict=True):
            end = start + outline.shape[0]
            color = colors[i]
            cv2.fillPoly(image, [pix[start:end]], (int(color[0]), int(color[1]), int(color[2])),
                         lineType=cv2.LINE_8, shift=_SHIFT)
            start = end
        return image

    def _polygons(self, scene: SceneState, cam_pos: FloatArray) -> _Polygons:
        """Everything in the scene as quads; the table and box floors sort first."""
        geo = self.geometry
        polys = _Polygons()
        polys.add(self._table, np.asarray(TABLE_COLOR, float), np.array([2 * _FLOOR_DEPTH]))
        for i in range(N_BLOCKS):
            base = BLOCK_COLORS[i]
            polys.add((self._floor + scene.boxes[i])[None], _lighter(base, 0.55),
                      np.array([_FLOOR_DEPTH]))
            walls = self._walls + scene.boxes[i]
            polys.add(walls, _shade(_lighter(base, 0.25)[None], self._wall_normals),
                      np.linalg.norm(walls.mean(axis=1) - cam_pos, axis=1))
        block_half = np.full(3, geo.block_size / 2)
        for i in range(N_BLOCKS):
            polys.add_cuboid(scene.blocks[i], np.eye(3), block_half, BLOCK_COLORS[i], cam_pos)
        rot = scene.tcp[:3, :3]
        finger_half = np.array([0.006, 0.011, 0.025])
        for sign in (-1.0, 1.0):
            offset = np.array([sign * (scene.width / 2 + finger_half[0]), 0.0,
                               -finger_half[2] + 0.005])
            polys.add_cuboid(scene.tcp[:3, 3] + rot @ offset, rot, finger_half, FINGER_COLOR,
                             cam_pos)
        return polys


def _clip_near(poly: FloatArray) -> FloatArray:
    """Sutherland–Hodgman clip of a convex polygon (optical frame) to z ≥ near."""
    inside = poly[:, 2] >= _NEAR
    if inside.all():
        return poly
    if not inside.any():
        return poly[:0]
    out: list[FloatArray] = []
    n = poly.shape[0]
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        a_in, b_in = a[2] >= _NEAR, b[2] >= _NEAR
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (_NEAR - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


def _subdivide(poly: FloatArray, step: float = 0.02, most: int = 16) -> FloatArray:
    """Points along every edge, about ``step`` apart (fisheye maps lines to curves)."""
    edges = np.concatenate([poly[1:], poly[:1]]) - poly
    longest = float(np.sqrt((edges * edges).sum(axis=1).max()))
    k = min(most, max(1, math.ceil(longest / step)))
    t = _FRACTIONS[k]
    return (poly[:, None, :] + t[None, :, None] * edges[:, None, :]).reshape(-1, 3)


_FRACTIONS = {k: np.arange(k) / k for k in range(1, 17)}
