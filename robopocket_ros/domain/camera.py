"""The camera model a phone announces in ``hello`` (and the bridge latches as CameraInfo)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.errors import CameraModelError

CameraKind = Literal['fisheye', 'pinhole']
DISTORTION_LENGTH: dict[str, tuple[int, ...]] = {'fisheye': (4,), 'pinhole': (0, 4, 5, 8)}
"""Allowed distortion vector lengths: OpenCV fisheye k1..k4; pinhole plumb_bob k1,k2,p1,p2[,k3]."""


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics: ``fisheye`` is OpenCV's equidistant model, ``pinhole`` is plumb_bob."""

    model: CameraKind
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.model not in DISTORTION_LENGTH:
            raise CameraModelError(f"camera model {self.model!r} is not 'fisheye' or 'pinhole'")
        if self.width <= 0 or self.height <= 0:
            raise CameraModelError(f'camera size {self.width}×{self.height} must be positive')
        values = (self.fx, self.fy, self.cx, self.cy, *self.distortion)
        if not all(math.isfinite(v) for v in values):
            raise CameraModelError('camera intrinsics must be finite numbers')
        if self.fx <= 0 or self.fy <= 0:
            raise CameraModelError(f'focal lengths must be positive, got {self.fx}, {self.fy}')
        if len(self.distortion) not in DISTORTION_LENGTH[self.model]:
            raise CameraModelError(
                f'{self.model} distortion needs {DISTORTION_LENGTH[self.model]} coefficients, '
                f'got {len(self.distortion)}'
            )

    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """The 3×3 intrinsic matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion_array(self) -> npt.NDArray[np.float64]:
        """Distortion coefficients as OpenCV wants them (4 zeros for an undistorted pinhole)."""
        coeffs = self.distortion or (0.0, 0.0, 0.0, 0.0)
        return np.asarray(coeffs, dtype=np.float64)

    def resized(self, width: int, height: int) -> CameraModel:
        """The same camera for images scaled to ``width``×``height`` (intrinsics scaled,
        distortion kept)."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        return CameraModel(self.model, width, height, self.fx * sx, self.fy * sy,
                           self.cx * sx, self.cy * sy, self.distortion)
