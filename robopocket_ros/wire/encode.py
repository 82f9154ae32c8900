"""The frame contract's encodings as plain values, for any message library.

The live nodes build rclpy messages from these (:mod:`robopocket_ros.msg_adapters`) and the
simulation's bag synthesiser builds rosbags messages from the same values
(:mod:`robopocket_ros.sim.recording`), so a verdict or a CameraInfo reads the same whatever
wrote it. :mod:`.decode` reads them back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.camera import CameraKind, CameraModel
from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.wire.decode import FEATURES_KEY, METRIC_PREFIX, TRACKING_STAMP_KEY
from robopocket_ros.wire.errors import WireError
from robopocket_ros.wire.topics import TRACKING_STATES

_TO_ROS: dict[CameraKind, str] = {'fisheye': 'equidistant', 'pinhole': 'plumb_bob'}


@dataclass(frozen=True)
class StatusFields:
    """The fields of one diagnostic_msgs/DiagnosticStatus."""

    level: Level
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class CameraInfoFields:
    """The fields of a sensor_msgs/CameraInfo besides its header (R is the identity)."""

    width: int
    height: int
    distortion_model: str
    d: tuple[float, ...]
    k: npt.NDArray[np.float64]
    r: npt.NDArray[np.float64]
    p: npt.NDArray[np.float64]


def verdict_fields(v: Verdict) -> StatusFields:
    """A frame verdict as the ``<device>/frame`` status: message the comma-joined reasons
    (``ok`` when there are none), key/values ``seq``, ``stamp_ns``, ``valid``, ``reasons``,
    ``metric.<name>`` per metric and ``joints`` when solved."""
    for reason in v.reasons:
        if not reason or ',' in reason:
            raise WireError(f'verdict reason {reason!r} must be non-empty and comma-free')
    reasons = ','.join(v.reasons)
    values = [('seq', str(v.seq)), ('stamp_ns', str(v.stamp_ns)),
              ('valid', 'true' if v.valid else 'false'), ('reasons', reasons)]
    values += [(METRIC_PREFIX + name, repr(float(value))) for name, value in v.metrics.items()]
    if v.joints is not None:
        values.append(('joints', ','.join(repr(float(q)) for q in v.joints)))
    return StatusFields(v.level, f'{v.device}/frame', reasons or 'ok', v.device, tuple(values))


def tracking_fields(device: str, state: str, features: int, stamp_ns: int) -> StatusFields:
    """A ``<device>/tracking`` status of the frame at ``stamp_ns``: OK when normal, WARN
    when limited, ERROR when lost; key/values ``features`` and ``stamp_ns``."""
    if state not in TRACKING_STATES:
        raise WireError(f'tracking state {state!r} is not one of {TRACKING_STATES}')
    if isinstance(features, bool) or not isinstance(features, int) or features < 0:
        raise WireError(f'feature count must be a non-negative integer, got {features!r}')
    level = (Level.OK if state == 'normal'
             else Level.ERROR if state == 'not_available' else Level.WARN)
    return StatusFields(level, f'{device}/tracking', state, device,
                        ((FEATURES_KEY, str(features)), (TRACKING_STAMP_KEY, str(stamp_ns))))


def camera_info_fields(model: CameraModel) -> CameraInfoFields:
    """The CameraInfo of a camera model: fisheye (OpenCV's equidistant, k1..k4) is
    ``equidistant``, pinhole ``plumb_bob`` (``rational_polynomial`` with 8 coefficients);
    K and P from the intrinsics, R the identity."""
    distortion_model = _TO_ROS[model.model]
    if model.model == 'pinhole' and len(model.distortion) == 8:
        distortion_model = 'rational_polynomial'
    k = model.matrix
    p = np.zeros((3, 4))
    p[:, :3] = k
    return CameraInfoFields(model.width, model.height, distortion_model,
                            tuple(float(c) for c in model.distortion), k.ravel(),
                            np.eye(3).ravel(), p.ravel())
