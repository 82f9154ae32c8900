"""Policy actions: future TCP poses relative to the current one (position + 6-D rotation)
plus the gripper width, 10 values per step (docs/design.md, The observation contract)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from robopocket_ros.geometry import pose9_from_matrix, pose9_to_matrix, relative
from robopocket_ros.observation import ObservationError

ACTION_DIM = 10
"""x, y, z, r6d (6), gripper width."""


def encode_actions(
    current: npt.NDArray[np.float64],
    future: npt.NDArray[np.float64],
    widths: npt.NDArray[np.float64],
) -> npt.NDArray[np.float32]:
    """(T, 10) actions of future world poses (T, 4, 4) and widths (T,) seen from ``current``."""
    rel = relative(current, future)
    return np.concatenate(
        [pose9_from_matrix(rel), np.asarray(widths, dtype=np.float64)[:, None]], axis=-1
    ).astype(np.float32)


def decode_actions(
    current: npt.NDArray[np.float64], actions: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """World poses (T, 4, 4) and widths (T,) of (T, 10) actions taken from ``current``."""
    a = np.asarray(actions, dtype=np.float64)
    if a.shape[-1] != ACTION_DIM:
        raise ObservationError(f'actions must have {ACTION_DIM} values per step, got {a.shape}')
    poses = np.asarray(current, dtype=np.float64) @ pose9_to_matrix(a[..., :9])
    return poses, a[..., 9].copy()
