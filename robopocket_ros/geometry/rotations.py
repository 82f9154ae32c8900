"""The 6-D rotation representation (first two columns of the matrix) and 9-D poses."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from robopocket_ros.geometry.errors import GeometryError
from robopocket_ros.geometry.poses import FloatArray


def rot6d_from_matrix(rot: npt.ArrayLike) -> FloatArray:
    """6-D rotation(s): the first two columns of (..., 3, 3) matrices, column after column."""
    r = np.asarray(rot, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise GeometryError(f'rotation must be 3×3, got {r.shape}')
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def matrix_from_rot6d(rot6d: npt.ArrayLike) -> FloatArray:
    """Rotation matrices (..., 3, 3) from 6-D vectors by Gram–Schmidt (any scale accepted)."""
    v = np.asarray(rot6d, dtype=np.float64)
    if v.shape[-1:] != (6,):
        raise GeometryError(f'6-D rotation must have 6 components, got {v.shape}')
    a, b = v[..., :3], v[..., 3:]
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    if not np.all(np.isfinite(v)) or np.any(na < 1e-9):
        raise GeometryError('6-D rotation is degenerate (non-finite or zero first column)')
    c1 = a / na
    b = b - np.sum(c1 * b, axis=-1, keepdims=True) * c1
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    if np.any(nb < 1e-9):
        raise GeometryError('6-D rotation is degenerate (columns are parallel)')
    c2 = b / nb
    c3 = np.cross(c1, c2)
    return np.stack([c1, c2, c3], axis=-1)


def pose9_from_matrix(matrix: npt.ArrayLike) -> FloatArray:
    """``[x, y, z, r6d...]`` (9 values) of 4×4 pose(s): the policy's pose encoding."""
    m = np.asarray(matrix, dtype=np.float64)
    return np.concatenate([m[..., :3, 3], rot6d_from_matrix(m[..., :3, :3])], axis=-1)


def pose9_to_matrix(pose9: npt.ArrayLike) -> FloatArray:
    """4×4 pose(s) from ``[x, y, z, r6d...]``."""
    p = np.asarray(pose9, dtype=np.float64)
    if p.shape[-1:] != (9,):
        raise GeometryError(f'9-D pose must have 9 components, got {p.shape}')
    out = np.zeros((*p.shape[:-1], 4, 4))
    out[..., :3, :3] = matrix_from_rot6d(p[..., 3:])
    out[..., :3, 3] = p[..., :3]
    out[..., 3, 3] = 1.0
    return out


def rotation_angle(rot_a: npt.ArrayLike, rot_b: npt.ArrayLike) -> FloatArray:
    """Angle in radians of the rotation between (..., 3, 3) matrices a and b."""
    a = np.asarray(rot_a, dtype=np.float64)
    b = np.asarray(rot_b, dtype=np.float64)
    trace = np.einsum('...ij,...ij->...', a, b)
    return np.asarray(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def rotation_log(rot: npt.ArrayLike) -> FloatArray:
    """The axis-angle vector (radians, length = angle) of a 3×3 rotation matrix."""
    r = np.ascontiguousarray(rot, dtype=np.float64)
    if r.shape != (3, 3):
        raise GeometryError(f'rotation must be 3×3, got {r.shape}')
    vec, _ = cv2.Rodrigues(r)
    return np.asarray(vec, dtype=np.float64).ravel()


def rotation_exp(vec: npt.ArrayLike) -> FloatArray:
    """The 3×3 rotation matrix of an axis-angle vector (inverse of :func:`rotation_log`)."""
    v = np.ascontiguousarray(vec, dtype=np.float64)
    if v.shape != (3,):
        raise GeometryError(f'axis-angle vector must have 3 components, got {v.shape}')
    rot, _ = cv2.Rodrigues(v.reshape(3, 1))
    return np.asarray(rot, dtype=np.float64)
