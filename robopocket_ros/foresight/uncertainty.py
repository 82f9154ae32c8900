"""Where the policy is unsure: K sampled plans of one query, the one shown and their spread.

The foresight shown is the **medoid** of the samples, the plan whose waypoint positions lie
closest (summed distance) to the other samples': always a plan the policy proposed. The
mean of the samples would not be: between two modes (around an obstacle left or right) it
is a path through the middle that no sample takes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.trajectory import Trajectory
from robopocket_ros.geometry import GeometryError
from robopocket_ros.wire.topics import GRIPPER_STROKE_M

GRIP_CLOSED_M: Final = GRIPPER_STROKE_M / 2
"""A waypoint width below this counts as closed (half the default gripper's stroke)."""


@dataclass(frozen=True)
class PlanSpread:
    """K plans of one query (world trajectories), the one shown and how far they differ."""

    chosen: int
    """Index of the medoid plan, the foresight shown."""
    trajectories: tuple[Trajectory, ...]
    spread: npt.NDArray[np.float64]
    """(N,) per waypoint, RMS distance (m) of the samples' positions from their mean."""
    gripper_disagreement: npt.NDArray[np.float64]
    """(N,) per waypoint, 2·min(p, 1 − p) for the share p of samples closed there: 0 when
    all agree, 1 at an even split."""

    @property
    def foresight(self) -> Trajectory:
        """The chosen plan."""
        return self.trajectories[self.chosen]

    @property
    def samples(self) -> int:
        """K, the number of plans."""
        return len(self.trajectories)

    @property
    def max_spread(self) -> float:
        """The largest waypoint spread (m)."""
        return float(self.spread.max())


def plan_spread(trajectories: Sequence[Trajectory],
                closed_below: float = GRIP_CLOSED_M) -> PlanSpread:
    """The medoid, spread and gripper disagreement of K ≥ 1 plans of equal length (one
    plan: spread and disagreement all 0). Medoid ties go to the lowest index."""
    if not trajectories:
        raise GeometryError('plan spread needs at least one plan')
    lengths = {len(t) for t in trajectories}
    if len(lengths) != 1:
        raise GeometryError(f'plans must have the same number of waypoints, got {lengths}')
    positions = np.stack([t.poses[:, :3, 3] for t in trajectories])           # (K, N, 3)
    apart = np.linalg.norm(positions[:, None] - positions[None], axis=-1)      # (K, K, N)
    chosen = int(np.argmin(apart.sum(axis=(1, 2))))
    offsets = positions - positions.mean(axis=0)
    spread = np.sqrt((offsets ** 2).sum(axis=-1).mean(axis=0))
    closed = (np.stack([t.widths for t in trajectories]) < closed_below).mean(axis=0)
    disagreement = 2.0 * np.minimum(closed, 1.0 - closed)
    return PlanSpread(chosen, tuple(trajectories), spread, disagreement)
