"""The printed ArUco marker both phones of a rig see, and its pose in one camera image.

Marker frame (OpenCV's for a square marker): origin at the centre of the black square, x to
the right and y up as the marker is printed, z out of the paper towards the viewer. Its
corners, in ArUco's order (top-left, top-right, bottom-right, bottom-left), are
``(∓s/2, ±s/2, 0)`` with ``s`` the side of the black square (``MarkerSpec.size_m``).

:class:`MarkerDetector` finds the marker with ``cv2.aruco.ArucoDetector``, locates its
corners again from its four edges (robopocket_ros.rig.corners) in undistorted coordinates of
the camera model (pinhole plumb_bob or fisheye equidistant), and solves the pose with
``cv2.solvePnPGeneric(SOLVEPNP_IPPE_SQUARE)``, each of IPPE's two solutions refined by
Levenberg–Marquardt. A sighting is refused (:class:`DetectionLimits`) when the marker is too
small, seen too obliquely, reprojects badly, or when the two refined solutions stay apart in
rotation yet explain the corners about equally well (the planar pose ambiguity of a small
marker seen nearly head-on).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple, get_args

import cv2
import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.foresight.project import project_points
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.geometry.rotations import rotation_angle
from robopocket_ros.rig.corners import refine_corners, undistort_pixels
from robopocket_ros.rig.errors import RigError
from robopocket_ros.util.config_meta import setting

ArucoDictionary = Literal[
    'DICT_4X4_50', 'DICT_4X4_100', 'DICT_4X4_250', 'DICT_5X5_50', 'DICT_5X5_100',
    'DICT_6X6_50', 'DICT_6X6_250', 'DICT_7X7_50', 'DICT_ARUCO_ORIGINAL',
    'DICT_APRILTAG_36h11',
]
ARUCO_DICTIONARIES: tuple[str, ...] = get_args(ArucoDictionary)
"""The OpenCV dictionaries a rig marker may come from (``cv2.aruco.<name>``)."""

Rejection = Literal['no_marker', 'too_small', 'too_oblique', 'reprojection', 'ambiguous',
                    'bad_image']
"""Why a frame gave no sighting (``bad_image``: the aligner could not decode the JPEG)."""


LM_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-12)
"""Levenberg–Marquardt refinement of each IPPE solution (IPPE alone is 1° off near a
frontal view, where its homography is least constrained)."""


@dataclass(frozen=True)
class MarkerSpec:
    """Which printed marker to look for and how big it really is."""

    dictionary: ArucoDictionary = setting('DICT_4X4_50', 'OpenCV ArUco dictionary of the '
                                          'printed marker: ' + ', '.join(ARUCO_DICTIONARIES))
    marker_id: int = setting(0, 'id of the marker in its dictionary', range=(0, 999))
    size_m: float = setting(0.10, 'side of the black square as printed, measured with a '
                            'ruler (m); every distance scales with it', range=(0.01, 2.0))

    def __post_init__(self) -> None:
        if self.dictionary not in ARUCO_DICTIONARIES:
            raise RigError(f'marker dictionary {self.dictionary!r} is not one of '
                           f'{ARUCO_DICTIONARIES}')
        count = self.aruco_dictionary().bytesList.shape[0]
        if not 0 <= self.marker_id < count:
            raise RigError(f'marker id {self.marker_id} is not in {self.dictionary} '
                           f'(ids 0..{count - 1})')
        if not (math.isfinite(self.size_m) and self.size_m > 0):
            raise RigError(f'marker size must be a positive length in metres, got '
                           f'{self.size_m}')

    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        """The OpenCV dictionary object."""
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def corners(self) -> FloatArray:
        """The black square's corners (4, 3) in the marker frame, in ArUco's order."""
        h = self.size_m / 2.0
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def image(self, side_px: int) -> npt.NDArray[np.uint8]:
        """The marker's black square (with its bits) as a ``side_px`` square grey image."""
        return np.asarray(cv2.aruco.generateImageMarker(self.aruco_dictionary(),
                                                        self.marker_id, side_px, borderBits=1),
                          dtype=np.uint8)

    def to_dict(self) -> dict[str, object]:
        """The spec as JSON-ready values."""
        return {'dictionary': self.dictionary, 'id': self.marker_id, 'size_m': self.size_m}


@dataclass(frozen=True)
class DetectionLimits:
    """When a sighting of the marker is too poor to use (docs/rigs.md, *Thresholds*)."""

    min_side_px: float = setting(
        30.0, 'shortest edge of the marker in the image (px); smaller sightings are refused '
        '(a 4x4 marker then has under 5 px per bit)', range=(4.0, 10000.0))
    max_oblique_deg: float = setting(
        60.0, 'largest angle between the marker normal and the line of sight (deg)',
        range=(0.0, 89.0))
    max_reprojection_px: float = setting(
        1.5, 'largest RMS distance between the detected corners and the solved pose\'s '
        'corners (px)', range=(0.01, 100.0))
    ambiguity_ratio: float = setting(
        1.5, 'the second pose solution must reproject this many times worse than the first '
        'unless both agree within ambiguity_deg', range=(1.0, 100.0))
    ambiguity_deg: float = setting(
        2.0, 'two pose solutions whose rotations are closer than this (deg) are one',
        range=(0.0, 180.0))

    def __post_init__(self) -> None:
        values = (self.min_side_px, self.max_oblique_deg, self.max_reprojection_px,
                  self.ambiguity_ratio, self.ambiguity_deg)
        if not all(math.isfinite(v) for v in values):
            raise RigError('detection limits must be finite numbers')
        if self.min_side_px <= 0 or self.max_reprojection_px <= 0:
            raise RigError('min_side_px and max_reprojection_px must be positive')
        if not 0 <= self.max_oblique_deg < 90:
            raise RigError(f'max_oblique_deg must be in [0, 90), got {self.max_oblique_deg}')
        if self.ambiguity_ratio < 1 or self.ambiguity_deg < 0:
            raise RigError('ambiguity_ratio must be at least 1 and ambiguity_deg at least 0')


@dataclass(frozen=True, eq=False)
class MarkerSighting:
    """The marker in one image: its pose in the camera's optical frame and how good it is."""

    marker_in_camera: FloatArray
    """4×4: the marker frame in ``<device>/camera_optical``."""
    reprojection_px: float
    side_px: float
    oblique_deg: float

    @property
    def distance_m(self) -> float:
        """From the camera to the marker's centre."""
        return float(np.linalg.norm(self.marker_in_camera[:3, 3]))


class Detection(NamedTuple):
    """What one image gave: a sighting, or None and why."""

    sighting: MarkerSighting | None
    reason: Rejection | None


def _pose(rvec: npt.NDArray[np.float64], tvec: npt.NDArray[np.float64]) -> FloatArray:
    pose = np.eye(4)
    pose[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
    pose[:3, 3] = np.asarray(tvec, dtype=np.float64).ravel()
    return pose


class MarkerDetector:
    """Finds one marker (``spec``) in RGB images and solves its pose; not thread-safe."""

    def __init__(self, spec: MarkerSpec, limits: DetectionLimits | None = None) -> None:
        self.spec = spec
        self.limits = limits or DetectionLimits()
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._params = params
        self._detector = cv2.aruco.ArucoDetector(spec.aruco_dictionary(), params)
        self._bits = int(spec.aruco_dictionary().markerSize)

    def detect(self, rgb: npt.NDArray[np.uint8], camera: CameraModel) -> Detection:
        """The marker's pose in the camera of ``rgb`` (intrinsics scaled to its size)."""
        cam = camera.resized(rgb.shape[1], rgb.shape[0])
        # ArUco's own size gate, a little below ours, so ours names the reason.
        self._params.minMarkerPerimeterRate = (0.5 * 4 * self.limits.min_side_px
                                               / max(rgb.shape[:2]))
        self._detector.setDetectorParameters(self._params)
        grey = np.asarray(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY),
                          dtype=np.uint8)
        found, ids, _ = self._detector.detectMarkers(grey)
        if ids is None:
            return Detection(None, 'no_marker')
        matches = [c for c, i in zip(found, ids.ravel(), strict=True)
                   if i == self.spec.marker_id]
        if len(matches) != 1:   # none, or the same id twice: which one is ours?
            return Detection(None, 'no_marker')
        corners = np.asarray(matches[0], dtype=np.float64).reshape(4, 2)
        side_px = float(np.min(np.linalg.norm(corners - np.roll(corners, -1, 0), axis=1)))
        if side_px < self.limits.min_side_px:
            return Detection(None, 'too_small')
        rays = refine_corners(grey, corners, cam, self._bits)
        if rays is None:
            rays = undistort_pixels(cam, corners)
        return self._solve(rays, cam, side_px)

    def _solve(self, rays: FloatArray, cam: CameraModel, side_px: float) -> Detection:
        """IPPE (both solutions, refined) on the undistorted corners, then the limits."""
        corners, _ = project_points(cam, np.eye(4), np.column_stack([rays, np.ones(4)]))
        obj, img = self.spec.corners(), rays.reshape(4, 1, 2)
        _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, np.eye(3), np.zeros(4),
                                                 flags=cv2.SOLVEPNP_IPPE_SQUARE)
        poses = []
        for rvec, tvec in zip(rvecs, tvecs, strict=True):
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, np.eye(3), np.zeros(4), rvec, tvec,
                                              criteria=LM_CRITERIA)
            poses.append(_pose(np.asarray(rvec, np.float64), np.asarray(tvec, np.float64)))
        errors = [self._reprojection(p, corners, cam) for p in poses]
        order = np.argsort(errors)
        best = poses[order[0]]
        if len(poses) > 1:
            alt = poses[order[1]]
            apart = math.degrees(float(rotation_angle(best[:3, :3], alt[:3, :3])))
            if (errors[order[1]] < self.limits.ambiguity_ratio * errors[order[0]]
                    and apart > self.limits.ambiguity_deg):
                return Detection(None, 'ambiguous')
        if errors[order[0]] > self.limits.max_reprojection_px:
            return Detection(None, 'reprojection')
        to_camera = -best[:3, 3] / np.linalg.norm(best[:3, 3])
        oblique = math.degrees(math.acos(float(np.clip(best[:3, 2] @ to_camera, -1.0, 1.0))))
        if oblique > self.limits.max_oblique_deg:
            return Detection(None, 'too_oblique')
        return Detection(MarkerSighting(best, errors[order[0]], side_px, oblique), None)

    def _reprojection(self, pose: FloatArray, corners: FloatArray, cam: CameraModel
                      ) -> float:
        """RMS pixel distance of the pose's projected corners from the detected ones."""
        points = self.spec.corners() @ pose[:3, :3].T + pose[:3, 3]
        uv, _ = project_points(cam, np.eye(4), points)
        return float(np.sqrt(np.mean(np.sum((uv - corners) ** 2, axis=1))))
