"""One world for the two phones of a rig, from sightings of one printed marker.

Each phone tracks itself in its own AR world. A sighting (robopocket_ros.rig.marker) puts
the marker in that phone's world: ``T_world_marker = T_world_camera · T_camera_marker``,
with the camera pose from the frame's ``tcp_pose`` and the camera extrinsic
(``<device>/camera_optical`` in ``<device>/tcp``). :class:`MarkerTrack` keeps a device's
recent sightings and combines them robustly (:func:`combine_poses`); with both devices'
estimates, the right phone's world in the left phone's world is

    T_left_world←right_world = T_left_world_marker · inv(T_right_world_marker)

(:func:`align_worlds`, a :class:`WorldAlignment`). :class:`RigAligner` is the per-frame
entry point a node (or the bridge) calls: one JPEG frame of one device in, the alignment
once both devices have enough sightings out.
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.errors import ObservationError
from robopocket_ros.domain.observation import decode_jpeg
from robopocket_ros.geometry import (
    GeometryError,
    check_matrix,
    invert,
    matrix_from_pose7,
    matrix_to_pose7,
    quaternion_to_matrix,
    rotation_to_quaternion,
)
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.geometry.rotations import rotation_angle
from robopocket_ros.rig.errors import RigError
from robopocket_ros.rig.marker import Detection, DetectionLimits, MarkerDetector, MarkerSpec

OUTLIER_FACTOR = 3.0
"""A sighting farther than this many times the median residual from the estimate is an
outlier (translation and rotation separately)."""
MIN_GATE_M = 0.005
MIN_GATE_DEG = 1.0
"""The outlier gates never shrink below these (a good sighting's error can reach about half
of them, docs/rigs.md), so a tight cluster keeps its members."""
ERROR_PERCENTILE = 95.0

Side = Literal['left', 'right']


@dataclass(frozen=True, eq=False)
class MarkerEstimate:
    """The marker's pose in one device's world from its sightings, and their spread."""

    marker_in_world: FloatArray
    used: int
    """Sightings combined (the inliers)."""
    total: int
    """Sightings held."""
    error_m: float
    """95th percentile of the inliers' distances from the combined position (m)."""
    error_deg: float
    """95th percentile of the inliers' rotation angles from the combined rotation (deg)."""


def average_rotation(rotations: npt.ArrayLike) -> FloatArray:
    """The rotation (3×3) closest to rotations (N, 3, 3) in the chordal sense: the principal
    eigenvector of Σ q·qᵀ over their unit quaternions (sign-free)."""
    quats = rotation_to_quaternion(np.asarray(rotations, dtype=np.float64))
    _, vectors = np.linalg.eigh(quats.T @ quats)
    return quaternion_to_matrix(vectors[:, -1])


def _residuals(poses: FloatArray, centre: FloatArray, rotation: FloatArray
               ) -> tuple[FloatArray, FloatArray]:
    """Distances (m) and rotation angles (deg) of poses (N, 4, 4) from a pose's parts."""
    dist = np.linalg.norm(poses[:, :3, 3] - centre, axis=1)
    angles = np.degrees(rotation_angle(poses[:, :3, :3], rotation[None]))
    return dist, np.asarray(angles, dtype=np.float64)


def combine_poses(poses: npt.ArrayLike) -> MarkerEstimate:
    """One pose from several sightings of it (N, 4, 4), robust to outliers.

    Start from the median position and the average rotation; drop sightings farther than
    ``OUTLIER_FACTOR`` × the median residual (at least ``MIN_GATE_M`` / ``MIN_GATE_DEG``) in
    either; the estimate is the inliers' mean position and average rotation, the error their
    95th-percentile residuals from it.
    """
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (4, 4) or len(p) == 0:
        raise RigError(f'combine_poses needs poses of shape (N, 4, 4), N ≥ 1, got {p.shape}')
    dist, angles = _residuals(p, np.median(p[:, :3, 3], axis=0), average_rotation(p[:, :3, :3]))
    keep = ((dist <= max(OUTLIER_FACTOR * float(np.median(dist)), MIN_GATE_M))
            & (angles <= max(OUTLIER_FACTOR * float(np.median(angles)), MIN_GATE_DEG)))
    inliers = p[keep]
    pose = np.eye(4)
    pose[:3, :3] = average_rotation(inliers[:, :3, :3])
    pose[:3, 3] = inliers[:, :3, 3].mean(axis=0)
    dist, angles = _residuals(inliers, pose[:3, 3], pose[:3, :3])
    return MarkerEstimate(pose, int(keep.sum()), len(p),
                          float(np.percentile(dist, ERROR_PERCENTILE)),
                          float(np.percentile(angles, ERROR_PERCENTILE)))


class MarkerTrack:
    """One device's sightings of the marker in its world: the newest ``max_sightings``."""

    def __init__(self, max_sightings: int = 300) -> None:
        if max_sightings < 1:
            raise RigError(f'max_sightings must be at least 1, got {max_sightings}')
        self._poses: deque[FloatArray] = deque(maxlen=max_sightings)

    def __len__(self) -> int:
        return len(self._poses)

    def add(self, camera_in_world: npt.ArrayLike, marker_in_camera: npt.ArrayLike) -> FloatArray:
        """Add a sighting; returns the marker's pose in world it gives."""
        try:
            camera = check_matrix(camera_in_world)
        except GeometryError as exc:
            raise RigError(f'unusable camera pose: {exc}') from exc
        pose = camera @ np.asarray(marker_in_camera, dtype=np.float64)
        self._poses.append(pose)
        return pose

    def poses(self) -> FloatArray:
        """The marker's pose in world by each sighting held (N, 4, 4), oldest first."""
        held = list(self._poses)
        return np.stack(held) if held else np.zeros((0, 4, 4))

    def estimate(self) -> MarkerEstimate | None:
        """The combined estimate, None before the first sighting."""
        poses = self.poses()
        return combine_poses(poses) if len(poses) else None


@dataclass(frozen=True, eq=False)
class WorldAlignment:
    """The right phone's AR world in the left phone's: ``p_left = transform · p_right``."""

    rig: str
    left: str
    right: str
    transform: FloatArray
    """4×4: the right device's ``world`` in the left device's ``world``."""
    error_m: float
    """Position error of a point at the marker mapped right → left: the two devices'
    95th-percentile spreads added (conservative). Farther from the marker add the distance
    × ``error_deg`` in radians."""
    error_deg: float
    """Rotation error: the two devices' 95th-percentile rotation spreads added."""
    observations: dict[str, int]
    """Sightings used per side (``left``, ``right``)."""
    stamp_ns: int = 0
    """The newest frame that went into it."""
    marker: MarkerSpec = field(default_factory=MarkerSpec)
    marker_in_left: FloatArray = field(default_factory=lambda: np.eye(4))
    marker_in_right: FloatArray = field(default_factory=lambda: np.eye(4))

    def to_dict(self) -> dict[str, Any]:
        """The JSON schema of ``/rig/<rig>/alignment`` (docs/topics.md)."""
        def pose7(m: FloatArray) -> list[float]:
            return [float(v) for v in matrix_to_pose7(m)]

        return {'rig': self.rig, 'left': self.left, 'right': self.right,
                'stamp_ns': int(self.stamp_ns), 'right_world_in_left': pose7(self.transform),
                'error_m': float(self.error_m), 'error_deg': float(self.error_deg),
                'observations': {k: int(v) for k, v in self.observations.items()},
                'marker': self.marker.to_dict(),
                'marker_in_left': pose7(self.marker_in_left),
                'marker_in_right': pose7(self.marker_in_right)}

    def to_json(self) -> str:
        """Compact JSON."""
        return json.dumps(self.to_dict(), separators=(',', ':'), allow_nan=False)

    @classmethod
    def from_json(cls, text: str | bytes) -> WorldAlignment:
        """Parse :meth:`to_json`'s output; raises RigError naming what is wrong."""
        try:
            data = json.loads(text)
            marker = data['marker']
            return cls(
                rig=str(data['rig']), left=str(data['left']), right=str(data['right']),
                transform=matrix_from_pose7(data['right_world_in_left']),
                error_m=float(data['error_m']), error_deg=float(data['error_deg']),
                observations={str(k): int(v) for k, v in data['observations'].items()},
                stamp_ns=int(data['stamp_ns']),
                marker=MarkerSpec(marker['dictionary'], int(marker['id']),
                                  float(marker['size_m'])),
                marker_in_left=matrix_from_pose7(data['marker_in_left']),
                marker_in_right=matrix_from_pose7(data['marker_in_right']))
        except (ValueError, KeyError, TypeError, AttributeError, GeometryError) as exc:
            raise RigError(f'not a world alignment: {exc!r}') from exc


def align_worlds(left: MarkerEstimate, right: MarkerEstimate, *, rig: str = '',
                 left_device: str = 'left', right_device: str = 'right', stamp_ns: int = 0,
                 marker: MarkerSpec | None = None) -> WorldAlignment:
    """The right device's world in the left's from each one's estimate of the marker."""
    return WorldAlignment(
        rig=rig, left=left_device, right=right_device,
        transform=left.marker_in_world @ invert(right.marker_in_world),
        error_m=left.error_m + right.error_m, error_deg=left.error_deg + right.error_deg,
        observations={'left': left.used, 'right': right.used}, stamp_ns=stamp_ns,
        marker=marker or MarkerSpec(), marker_in_left=left.marker_in_world,
        marker_in_right=right.marker_in_world)


class RigAligner:
    """The alignment of one rig, fed frame by frame (not thread-safe: one caller).

    ``add_frame`` takes one device's image (JPEG bytes or RGB), its camera model and the
    camera's pose in that device's world (``tcp_pose · tcp_to_camera``); once both devices
    hold ``min_sightings`` sightings, :meth:`alignment` gives the worlds' alignment from the
    newest ``max_sightings`` of each.
    """

    def __init__(self, rig: str, left: str, right: str, marker: MarkerSpec | None = None,
                 limits: DetectionLimits | None = None, *, min_sightings: int = 10,
                 max_sightings: int = 300) -> None:
        if left == right:
            raise RigError(f'the two arms of rig {rig!r} must be different devices, got '
                           f'{left!r} twice')
        if not 1 <= min_sightings <= max_sightings:
            raise RigError(f'need 1 ≤ min_sightings ≤ max_sightings, got {min_sightings} and '
                           f'{max_sightings}')
        self.rig = rig
        self.marker = marker or MarkerSpec()
        self.min_sightings = min_sightings
        self.detector = MarkerDetector(self.marker, limits)
        self.tracks: dict[str, MarkerTrack] = {left: MarkerTrack(max_sightings),
                                               right: MarkerTrack(max_sightings)}
        self.sides: dict[Side, str] = {'left': left, 'right': right}
        self._stamp_ns = 0

    def add_frame(self, device: str, image: bytes | npt.NDArray[np.uint8],
                  camera: CameraModel, camera_in_world: npt.ArrayLike,
                  stamp_ns: int = 0) -> Detection:
        """Look for the marker in one frame of ``device``; a sighting joins its track.

        Never raises for what a frame holds: an undecodable JPEG is ``bad_image``, a frame
        without a usable marker gives the detector's reason.
        """
        track = self.tracks.get(device)
        if track is None:
            raise RigError(f'{device!r} is not an arm of rig {self.rig!r} '
                           f'({self.sides["left"]}, {self.sides["right"]})')
        try:
            rgb = decode_jpeg(image) if isinstance(image, bytes) else image
        except ObservationError:
            return Detection(None, 'bad_image')
        found = self.detector.detect(rgb, camera)
        if found.sighting is not None:
            track.add(camera_in_world, found.sighting.marker_in_camera)
            self._stamp_ns = max(self._stamp_ns, int(stamp_ns))
        return found

    def ready(self) -> bool:
        """Whether both devices hold ``min_sightings`` sightings."""
        return all(len(t) >= self.min_sightings for t in self.tracks.values())

    def alignment(self) -> WorldAlignment | None:
        """The worlds' alignment, None until :meth:`ready`."""
        if not self.ready():
            return None
        left, right = (self.tracks[self.sides[s]].estimate() for s in ('left', 'right'))
        assert left is not None and right is not None
        return align_worlds(left, right, rig=self.rig, left_device=self.sides['left'],
                            right_device=self.sides['right'], stamp_ns=self._stamp_ns,
                            marker=self.marker)
