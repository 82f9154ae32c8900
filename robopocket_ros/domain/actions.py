"""Policy actions: future TCP poses relative to the current one (position + 6-D rotation)
plus the gripper width, 10 values per step (docs/design.md, The observation contract).

A bimanual policy acts for both arms of a rig: 20 values per step, the left arm's 10 then
the right arm's, each relative to that arm's own current TCP pose.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.errors import ObservationError
from robopocket_ros.geometry import pose9_from_matrix, pose9_to_matrix, relative

ACTION_DIM = 10
"""x, y, z, r6d (6), gripper width."""

ArmTrajectory = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]
"""World poses (T, 4, 4) and gripper widths (T,) of one arm."""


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
) -> ArmTrajectory:
    """World poses (T, 4, 4) and widths (T,) of (T, 10) actions taken from ``current``."""
    a = np.asarray(actions, dtype=np.float64)
    if a.shape[-1] != ACTION_DIM:
        raise ObservationError(f'actions must have {ACTION_DIM} values per step, got {a.shape}')
    poses = np.asarray(current, dtype=np.float64) @ pose9_to_matrix(a[..., :9])
    return poses, a[..., 9].copy()


def encode_arm_actions(
    currents: Sequence[npt.NDArray[np.float64]],
    futures: Sequence[npt.NDArray[np.float64]],
    widths: Sequence[npt.NDArray[np.float64]],
) -> npt.NDArray[np.float32]:
    """(T, 10 · arms) actions: :func:`encode_actions` of each arm, in arm order."""
    return np.concatenate([encode_actions(c, f, w)
                           for c, f, w in zip(currents, futures, widths, strict=True)], axis=-1)


def decode_arm_actions(
    currents: Sequence[npt.NDArray[np.float64]], actions: npt.ArrayLike
) -> list[ArmTrajectory]:
    """Each arm's world poses and widths of (T, 10 · arms) actions, from its ``current``."""
    a = np.asarray(actions, dtype=np.float64)
    size = ACTION_DIM * len(currents)
    if a.shape[-1] != size:
        raise ObservationError(f'actions of {len(currents)} arms must have {size} values per '
                               f'step, got {a.shape}')
    return [decode_actions(c, a[..., i * ACTION_DIM:(i + 1) * ACTION_DIM])
            for i, c in enumerate(currents)]
