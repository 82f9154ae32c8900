"""Homogeneous poses and quaternions (x, y, z, w), vectorised over leading axes."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from robopocket_ros.geometry.errors import GeometryError

FloatArray = npt.NDArray[np.float64]

QUATERNION_MIN_NORM = 1e-6


def normalize_quaternion(q: npt.ArrayLike) -> FloatArray:
    """Unit quaternion(s) (x, y, z, w); raises GeometryError for NaN or zero-norm input."""
    quat = np.asarray(q, dtype=np.float64)
    if quat.shape[-1:] != (4,):
        raise GeometryError(f'quaternion must have 4 components (x, y, z, w), got {quat.shape}')
    if not np.all(np.isfinite(quat)):
        raise GeometryError(f'quaternion has non-finite components: {quat.tolist()}')
    norm = np.linalg.norm(quat, axis=-1, keepdims=True)
    if np.any(norm < QUATERNION_MIN_NORM):
        raise GeometryError(f'quaternion has (near) zero norm: {quat.tolist()}')
    return np.asarray(quat / norm, dtype=np.float64)


def quaternion_to_matrix(q: npt.ArrayLike) -> FloatArray:
    """Rotation matrix (..., 3, 3) of quaternion(s) (x, y, z, w), normalised first."""
    x, y, z, w = np.moveaxis(normalize_quaternion(q), -1, 0)
    rot = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return rot.reshape(*rot.shape[:-1], 3, 3)


def rotation_to_quaternion(rot: npt.ArrayLike) -> FloatArray:
    """Quaternion(s) (x, y, z, w) with w ≥ 0 of rotation matrices (..., 3, 3)."""
    r = np.asarray(rot, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise GeometryError(f'rotation must be 3×3, got {r.shape}')
    m00, m01, m02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    m10, m11, m12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    m20, m21, m22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    # Four candidate solutions; take the numerically largest denominator per element.
    cands = np.stack([
        np.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], -1),
        np.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], -1),
        np.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], -1),
        np.stack([m21 - m12, m02 - m20, m10 - m01, 1 + m00 + m11 + m22], -1),
    ], -2)
    diag = np.stack([cands[..., i, i] for i in range(4)], -1)
    best = np.argmax(diag, axis=-1)
    quat = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    return np.asarray(np.where(quat[..., 3:4] < 0, -quat, quat), dtype=np.float64)


def matrix_from_pose7(pose: npt.ArrayLike | Sequence[float]) -> FloatArray:
    """4×4 pose(s) from ``[x, y, z, qx, qy, qz, qw]``; rejects NaN and zero-norm quaternions."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape[-1:] != (7,):
        raise GeometryError(f'pose must be [x, y, z, qx, qy, qz, qw], got shape {p.shape}')
    if not np.all(np.isfinite(p[..., :3])):
        raise GeometryError(f'pose position has non-finite components: {p[..., :3].tolist()}')
    out = np.zeros((*p.shape[:-1], 4, 4))
    out[..., :3, :3] = quaternion_to_matrix(p[..., 3:])
    out[..., :3, 3] = p[..., :3]
    out[..., 3, 3] = 1.0
    return out


def matrix_to_pose7(matrix: npt.ArrayLike) -> FloatArray:
    """``[x, y, z, qx, qy, qz, qw]`` of 4×4 pose(s)."""
    m = check_matrix(matrix)
    return np.concatenate([m[..., :3, 3], rotation_to_quaternion(m[..., :3, :3])], axis=-1)


def check_matrix(matrix: npt.ArrayLike, tol: float = 1e-4) -> FloatArray:
    """The pose(s) as float64 (..., 4, 4), checked finite and rigid (orthonormal, det +1)."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape[-2:] != (4, 4):
        raise GeometryError(f'pose matrix must be 4×4, got {m.shape}')
    if not np.all(np.isfinite(m)):
        raise GeometryError('pose matrix has non-finite entries')
    rot = m[..., :3, :3]
    err = np.abs(np.swapaxes(rot, -1, -2) @ rot - np.eye(3)).max() if rot.size else 0.0
    if err > tol or np.any(np.abs(np.linalg.det(rot) - 1.0) > tol):
        raise GeometryError(f'pose matrix rotation is not orthonormal (error {err:.2e})')
    return m


def invert(matrix: npt.ArrayLike) -> FloatArray:
    """Inverse of rigid transform(s) (..., 4, 4)."""
    m = np.asarray(matrix, dtype=np.float64)
    rot_t = np.swapaxes(m[..., :3, :3], -1, -2)
    out = np.zeros_like(m)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -(rot_t @ m[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def relative(reference: npt.ArrayLike, poses: npt.ArrayLike) -> FloatArray:
    """Poses expressed in the reference frame: ``inv(reference) @ poses``."""
    return invert(reference) @ np.asarray(poses, dtype=np.float64)
