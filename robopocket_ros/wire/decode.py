"""Decoders of the frame contract's messages, written against message attributes.

rclpy messages and the rosbags messages of a recorded bag have the same attribute names, so
the live nodes and the dataset reader read a frame's messages with these same functions and
get the same values. Each raises :class:`WireError` saying what is wrong.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.errors import CameraModelError
from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.geometry import GeometryError, matrix_from_pose7
from robopocket_ros.wire.errors import WireError
from robopocket_ros.wire.topics import DISTORTION_MODELS, GRIPPER_JOINT, TRACKING_STATES

NS_PER_S = 1_000_000_000
JPEG_MAGIC = b'\xff\xd8\xff'
TRACKING_STAMP_KEY = 'stamp_ns'
"""Key/value of a ``tracking`` status that carries its frame's stamp (it has no header)."""
FEATURES_KEY = 'features'
METRIC_PREFIX = 'metric.'


def stamp_of(header: Any) -> int:
    """Integer nanoseconds of a std_msgs/Header's stamp."""
    return time_ns(header.stamp)


def time_ns(t: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time; rejects negative seconds and
    nanosec ≥ 1e9."""
    if t.sec < 0:
        raise WireError(f'Time has negative seconds ({t.sec})')
    if t.nanosec >= NS_PER_S:
        raise WireError(f'Time nanosec must be below 1e9, got {t.nanosec}')
    return int(t.sec) * NS_PER_S + int(t.nanosec)


def pose_matrix_of(pose: Any) -> npt.NDArray[np.float64]:
    """The 4×4 matrix of a geometry_msgs/Pose (quaternion normalised; NaN or zero norm
    raises GeometryError)."""
    p, q = pose.position, pose.orientation
    return matrix_from_pose7([p.x, p.y, p.z, q.x, q.y, q.z, q.w])


def pose_of(msg: Any) -> tuple[npt.NDArray[np.float64], int, str]:
    """``(4×4 pose, stamp_ns, frame_id)`` of a PoseStamped (``tcp_pose``, ``robot_base``)."""
    try:
        matrix = pose_matrix_of(msg.pose)
    except GeometryError as exc:
        raise WireError(f'unusable pose: {exc}') from exc
    return matrix, stamp_of(msg.header), str(msg.header.frame_id)


def joints_of(msg: Any) -> tuple[list[str], npt.NDArray[np.float64], int]:
    """``(names, positions, stamp_ns)`` of a JointState; names and positions must pair up
    and be finite."""
    names = [str(n) for n in msg.name]
    positions = np.array(msg.position, dtype=np.float64)
    if positions.shape != (len(names),):
        raise WireError(f'JointState has {len(names)} names but {positions.size} positions')
    if not np.all(np.isfinite(positions)):
        raise WireError(f'JointState positions must be finite, got {positions.tolist()}')
    return names, positions, stamp_of(msg.header)


def gripper_of(msg: Any) -> tuple[float, int]:
    """``(width in metres, stamp_ns)`` of a ``gripper`` JointState."""
    names, positions, stamp_ns = joints_of(msg)
    if GRIPPER_JOINT not in names:
        raise WireError(f'JointState has no {GRIPPER_JOINT!r} joint (names: {names})')
    return float(positions[names.index(GRIPPER_JOINT)]), stamp_ns


def extras_of(msg: Any) -> tuple[npt.NDArray[np.float32], int]:
    """``(values as float32, stamp_ns)`` of an ``extras/<name>`` JointState."""
    try:
        _, positions, stamp_ns = joints_of(msg)
    except WireError as exc:
        raise WireError(f'bad extras message: {exc}') from exc
    with np.errstate(over='ignore'):     # an overflow becomes inf, refused just below
        values = positions.astype(np.float32)
    if not np.all(np.isfinite(values)):
        raise WireError(f'extras values must be finite as float32, got {positions.tolist()}')
    return values, stamp_ns


def jpeg_of(msg: Any) -> tuple[bytes, int]:
    """``(JPEG bytes, stamp_ns)`` of a CompressedImage; rejects other formats and data that
    is not JPEG."""
    fmt = str(msg.format).lower()
    if 'jpeg' not in fmt and 'jpg' not in fmt:
        raise WireError(f"compressed image format {msg.format!r} is not 'jpeg'")
    data = bytes(msg.data)
    if data[:3] != JPEG_MAGIC:
        raise WireError(f'compressed image says {msg.format!r} but its data is not JPEG '
                        f'(first bytes {data[:4].hex()})')
    return data, stamp_of(msg.header)


def camera_of(msg: Any) -> CameraModel:
    """The camera model of a CameraInfo (intrinsics from K; raises on skew or unknown
    distortion models)."""
    kind = DISTORTION_MODELS.get(str(msg.distortion_model))
    if kind is None:
        raise WireError(f'camera distortion model {msg.distortion_model!r} is not one of '
                        f'{sorted(DISTORTION_MODELS)}')
    k = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not k.any():
        raise WireError('CameraInfo is uncalibrated (K is all zeros)')
    if k[0, 1] != 0.0 or k[1, 0] != 0.0 or not np.array_equal(k[2], [0.0, 0.0, 1.0]):
        raise WireError(f'camera K must be [fx 0 cx; 0 fy cy; 0 0 1], got {k.tolist()}')
    try:
        return CameraModel(model=kind, width=int(msg.width), height=int(msg.height),
                           fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]),
                           cy=float(k[1, 2]), distortion=tuple(float(c) for c in msg.d))
    except CameraModelError as exc:
        raise WireError(f'unusable CameraInfo: {exc}') from exc


def _values(status: Any) -> dict[str, str]:
    return {str(kv.key): str(kv.value) for kv in status.values}


def _require(values: dict[str, str], key: str, name: str) -> str:
    if key not in values:
        raise WireError(f'diagnostic status {name!r} lacks the key {key!r}')
    return values[key]


def level_of(status: Any) -> Level:
    """The level of a DiagnosticStatus (a byte in rclpy, an int in rosbags)."""
    raw = status.level
    value = raw[0] if isinstance(raw, bytes) else int(raw)
    try:
        return Level(value)
    except ValueError:
        raise WireError(f'diagnostic level {value} is not OK/WARN/ERROR/STALE') from None


def tracking_of(status: Any) -> tuple[str, int, int]:
    """``(state, features, stamp_ns)`` of a ``<device>/tracking`` status."""
    if status.message not in TRACKING_STATES:
        raise WireError(f'tracking state {status.message!r} is not one of {TRACKING_STATES}')
    values = _values(status)
    features = _require(values, FEATURES_KEY, status.name)
    stamp = _require(values, TRACKING_STAMP_KEY, status.name)
    try:
        return str(status.message), int(features), int(stamp)
    except ValueError:
        raise WireError(f'tracking status {status.name!r}: features {features!r} and '
                        f'stamp_ns {stamp!r} must be integers') from None


def verdict_of(status: Any) -> Verdict:
    """The verdict a ``<device>/frame`` DiagnosticStatus carries."""
    device = str(status.hardware_id)
    name = str(status.name)
    if name != f'{device}/frame':
        raise WireError(f'status {name!r} is not a frame verdict of {device!r}')
    values = _values(status)
    try:
        seq = int(_require(values, 'seq', name))
        stamp_ns = int(_require(values, 'stamp_ns', name))
        metrics = {k[len(METRIC_PREFIX):]: float(v) for k, v in values.items()
                   if k.startswith(METRIC_PREFIX)}
        joints_text = values.get('joints')
        joints = (None if joints_text is None
                  else tuple(float(q) for q in joints_text.split(',') if q))
    except ValueError as exc:
        raise WireError(f'status {name!r} has a malformed number: {exc}') from exc
    valid = _require(values, 'valid', name)
    if valid not in ('true', 'false'):
        raise WireError(f"status {name!r} valid must be 'true' or 'false', got {valid!r}")
    reasons = _require(values, 'reasons', name)
    return Verdict(device=device, seq=seq, stamp_ns=stamp_ns, valid=valid == 'true',
                   level=level_of(status), reasons=tuple(r for r in reasons.split(',') if r),
                   metrics=metrics, joints=joints)


def verdicts_of(array: Any) -> list[Verdict]:
    """The verdicts of a ``validity`` DiagnosticArray, in order (strict: any malformed
    status raises)."""
    return [verdict_of(s) for s in array.status]


def recorded_verdicts(array: Any) -> list[Verdict]:
    """The frame verdicts of a recorded ``validity`` array; statuses that are not frame
    verdicts, or are malformed, are skipped (a bad status never loses an episode)."""
    out = []
    for status in array.status:
        try:
            out.append(verdict_of(status))
        except WireError:
            continue
    return out
