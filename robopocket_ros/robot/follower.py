"""A kinematic joint trajectory follower, as ros2_control's joint_trajectory_controller
executes a positions-only trajectory: linear interpolation between the points, from the
position at the moment the trajectory starts, holding the last point afterwards.

A new trajectory replaces the one being executed (from where the joints are now); an empty
one stops: the joints hold where they are.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robopocket_ros.robot.errors import RobotError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class JointTrajectoryCommand:
    """A trajectory_msgs/JointTrajectory as the core sees it.

    ``start_ns`` 0 means "on receipt"; point i is due ``times_s[i]`` after the start.
    No points is the stop command.
    """

    joint_names: tuple[str, ...]
    times_s: FloatArray       # (k,)
    positions: FloatArray     # (k, n)
    start_ns: int = 0

    def __post_init__(self) -> None:
        times = np.asarray(self.times_s, dtype=np.float64).reshape(-1)
        positions = np.asarray(self.positions, dtype=np.float64).reshape(
            len(times), len(self.joint_names))
        if len(set(self.joint_names)) != len(self.joint_names):
            raise RobotError(f'joint names must be unique, got {list(self.joint_names)}')
        if not (np.isfinite(times).all() and np.isfinite(positions).all()):
            raise RobotError('trajectory times and positions must be finite')
        if len(times) and (times[0] <= 0 or np.any(np.diff(times) <= 0)):
            raise RobotError(f'time_from_start must be positive and increasing, got '
                             f'{times.tolist()}')
        if self.start_ns < 0:
            raise RobotError(f'start stamp must be >= 0, got {self.start_ns}')
        object.__setattr__(self, 'times_s', times)
        object.__setattr__(self, 'positions', positions)

    @property
    def is_stop(self) -> bool:
        """Whether this is the stop command (no points)."""
        return len(self.times_s) == 0


class TrajectoryFollower:
    """Joint positions over time for a fixed set of joints (see module docstring)."""

    def __init__(self, joint_names: Sequence[str], position: npt.ArrayLike) -> None:
        self.joint_names = tuple(joint_names)
        self.reset(position)

    def reset(self, position: npt.ArrayLike) -> None:
        """Put the joints at ``position`` and forget any trajectory."""
        q = np.asarray(position, dtype=np.float64)
        if q.shape != (len(self.joint_names),):
            raise RobotError(f'{q.size} positions for joints {list(self.joint_names)}')
        self._hold = q.copy()
        self._start_ns = 0
        self._times: FloatArray = np.zeros(0)
        self._points: FloatArray = np.zeros((0, q.size))

    @property
    def end_ns(self) -> int:
        """When the trajectory being executed reaches its last point (its start if none)."""
        if not len(self._times):
            return self._start_ns
        return self._start_ns + round(float(self._times[-1]) * 1e9)

    def command(self, cmd: JointTrajectoryCommand, now_ns: int) -> None:
        """Take a new trajectory (or stop) at ``now_ns``; its joints must be this follower's,
        in any order."""
        if set(cmd.joint_names) != set(self.joint_names) and not cmd.is_stop:
            raise RobotError(f'trajectory for joints {list(cmd.joint_names)}; this controller '
                             f'has {list(self.joint_names)}')
        current = self.sample(now_ns)
        self._hold = current
        self._start_ns = cmd.start_ns or now_ns
        if cmd.is_stop:
            self._start_ns = now_ns
            self._times = np.zeros(0)
            self._points = np.zeros((0, current.size))
            return
        order = [cmd.joint_names.index(name) for name in self.joint_names]
        self._times = cmd.times_s
        self._points = cmd.positions[:, order]

    def sample(self, now_ns: int) -> FloatArray:
        """The joint positions at ``now_ns``."""
        if not len(self._times):
            return self._hold.copy()
        t = (now_ns - self._start_ns) * 1e-9
        times: FloatArray = np.concatenate([[0.0], self._times])
        points: FloatArray = np.vstack([self._hold, self._points])
        if t <= 0:
            return self._hold.copy()
        if t >= times[-1]:
            last: FloatArray = points[-1].copy()
            return last
        j = int(np.searchsorted(times, t, side='right'))
        alpha = (t - times[j - 1]) / (times[j] - times[j - 1])
        out: FloatArray = (1 - alpha) * points[j - 1] + alpha * points[j]
        return out
