"""Sub-pixel corners of a marker's black square from its four edges.

ArUco's corner refinement (``cornerSubPix``) is made for the saddle corners of a
chessboard; on the outer corner of a marker, whose window also holds the edges of the
inner bits, it is off by up to 0.3 px on clean synthetic images, which tilts a 60 px
marker by 2° when seen from the front. Here each edge is located instead: along the middle
70 % of each side, every pixel, the grey profile across the edge (within the black border
on one side and the white quiet zone on the other) crosses the midpoint of its dark and
bright levels at the edge; those points are undistorted with the camera model, a straight
line is fitted through each side's points (a straight edge is straight in undistorted
coordinates, fisheye included), and adjacent lines are intersected.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.geometry.poses import FloatArray

MIN_CONTRAST = 20.0
"""Grey levels between the dark and bright ends of a profile for it to count."""
MIN_POINTS = 5
"""Edge points a side needs for its line."""
PROFILE_STEP_PX = 0.1
SPAN = (0.15, 0.85)
"""The stretch of each side sampled (fractions from its first corner)."""


def undistort_pixels(camera: CameraModel, pixels: npt.ArrayLike) -> FloatArray:
    """Normalised image coordinates (N, 2), x/z and y/z of the rays, of pixels (N, 2)."""
    pts = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    if camera.model == 'fisheye':
        out = cv2.fisheye.undistortPoints(pts, camera.matrix, camera.distortion_array)
    else:
        out = cv2.undistortPoints(pts, camera.matrix, camera.distortion_array)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def _edge_points(grey: npt.NDArray[np.float32], a: FloatArray, b: FloatArray,
                 outward: FloatArray, reach: float) -> FloatArray:
    """Where the dark-to-bright profiles across side a→b cross their mid level (M, 2)."""
    length = float(np.linalg.norm(b - a))
    along = np.linspace(*SPAN, max(MIN_POINTS, int(length * (SPAN[1] - SPAN[0]))))
    base = a + along[:, None] * (b - a)
    offsets = np.arange(-reach, reach + PROFILE_STEP_PX / 2, PROFILE_STEP_PX)
    samples = base[:, None, :] + offsets[None, :, None] * outward
    profile = cv2.remap(grey, samples[..., 0].astype(np.float32),
                        samples[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    low, high = profile.min(axis=1), profile.max(axis=1)
    level = (low + high) / 2.0
    points = []
    for k in np.flatnonzero(high - low >= MIN_CONTRAST):
        above = np.flatnonzero(profile[k] >= level[k])
        if above.size == 0 or above[0] == 0:
            continue
        i = above[0]                       # the first sample past the mid level
        p0, p1 = profile[k, i - 1], profile[k, i]
        s = offsets[i - 1] + (level[k] - p0) / (p1 - p0) * PROFILE_STEP_PX
        points.append(base[k] + s * outward)
    return np.asarray(points, dtype=np.float64).reshape(-1, 2)


def _line(points: FloatArray) -> FloatArray:
    """The homogeneous line (a, b, c), a·x + b·y + c = 0, fitted through points (N, 2)."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre)
    normal = vt[1]
    return np.array([normal[0], normal[1], -float(normal @ centre)])


def refine_corners(grey: npt.NDArray[np.uint8], corners: npt.ArrayLike, camera: CameraModel,
                   bits: int) -> FloatArray | None:
    """The black square's corners (4, 2) in normalised image coordinates, from its edges in
    ``grey`` near the detected ``corners`` (4, 2, pixels, ArUco's order); ``bits``: the
    marker's bits per side (its border adds one module on each side). None when an edge
    cannot be located (too little contrast or quiet zone)."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    image = grey.astype(np.float32)
    centre = c.mean(axis=0)
    lines = []
    for i in range(4):
        a, b = c[i], c[(i + 1) % 4]
        direction = (b - a) / np.linalg.norm(b - a)
        outward = np.array([direction[1], -direction[0]])
        if outward @ ((a + b) / 2 - centre) < 0:
            outward = -outward
        module = float(np.linalg.norm(b - a)) / (bits + 2)
        reach = float(np.clip(0.45 * module, 1.0, 4.0))
        points = _edge_points(image, a, b, outward, reach)
        if len(points) < MIN_POINTS:
            return None
        lines.append(_line(undistort_pixels(camera, points)))
    out = np.empty((4, 2))
    for i in range(4):     # corner i joins side i-1 (corner i-1 → i) and side i (i → i+1)
        x, y, w = np.cross(lines[i - 1], lines[i])
        if abs(w) < 1e-12:
            return None
        out[i] = (x / w, y / w)
    return out
