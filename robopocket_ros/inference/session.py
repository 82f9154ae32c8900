"""Per-device state of the inference server: frame assembly and the query rules.

A phone frame reaches ROS as several messages with one stamp; the frame contract's
:class:`~robopocket_ros.wire.join.FrameJoin` (``exact`` rule) joins them back into a
:class:`TimedFrame`. :class:`DeviceSession` holds a device's latest frame, robot base,
episode state and current plan, and decides when a frame fires a query (docs/policy.md,
"Query rules"):

- ``start``: the first complete frame after an episode starts (and, with
  ``query_outside_episodes``, the first frame a device ever sends);
- ``horizon``: the operator reached the end of the execution horizon: ``time`` — the frame
  is at least exec_horizon·action_dt after the frame the current plan was predicted from;
  ``pose`` — the TCP is within ``reach_distance_m`` of the plan's exec_horizon-th waypoint;
  ``either`` (default) — whichever comes first;
- ``intervene``: the phone's button: a query from the latest frame at once, which
  pre-empts (replaces) a query that is scheduled but not yet running.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.domain.trajectory import Trajectory
from robopocket_ros.inference.errors import InferenceError
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire.join import FrameJoin

QueryPolicy = Literal['time', 'pose', 'either']
QUERY_POLICIES: tuple[QueryPolicy, ...] = get_args(QueryPolicy)
Trigger = Literal['start', 'horizon', 'intervene']


@dataclass(frozen=True)
class QueryRules:
    """When a frame fires a query (module docstring)."""

    policy: QueryPolicy = setting('either', 'when the operator reached the end of the '
                                  'execution horizon: time, pose or either (first of the two)')
    reach_distance_m: float = setting(0.02, 'pose rule: TCP within this distance (m) of the '
                                      'exec_horizon-th waypoint', range=(0.0, 1.0))
    query_outside_episodes: bool = setting(True, 'also serve foresight while no episode is '
                                           'recording (the first frame of a device fires)')

    def __post_init__(self) -> None:
        if self.policy not in QUERY_POLICIES:
            raise InferenceError(f'query policy {self.policy!r} not in {QUERY_POLICIES}')
        if self.reach_distance_m < 0:
            raise InferenceError('reach_distance_m must be ≥ 0')


@dataclass
class Plan:
    """The foresight in effect: from which frame, and its world waypoints."""

    query: int
    frame_stamp_ns: int
    trajectory: Trajectory


@dataclass
class DeviceSession:
    """One device's persistent state on the inference server."""

    device: str
    rules: QueryRules = field(default_factory=QueryRules)
    join: FrameJoin = field(default_factory=lambda: FrameJoin('exact', need_image=True))
    robot_base: npt.NDArray[np.float64] | None = None
    episode: EpisodeEvent | None = None
    latest: TimedFrame | None = None
    plan: Plan | None = None
    in_flight: int | None = None
    armed: Trigger | None = None
    next_query: int = 0

    def __post_init__(self) -> None:
        if self.rules.query_outside_episodes:
            self.armed = 'start'

    @property
    def in_episode(self) -> bool:
        """Whether an episode is being recorded."""
        return self.episode is not None and self.episode.action == 'start'

    def on_episode(self, event: EpisodeEvent) -> None:
        """An episode event: a start arms a query on the next frame."""
        self.episode = event
        if event.action == 'start':
            self.armed = 'start'
            self.plan = None

    def on_frame(self, frame: TimedFrame, exec_horizon: int, action_dt: float
                 ) -> Trigger | None:
        """Record a complete frame; return why it fires a query, or None."""
        self.latest = frame
        if not (self.in_episode or self.rules.query_outside_episodes) and self.armed != 'start':
            return None
        if self.in_flight is not None:
            return None
        if self.armed is not None:
            return self.armed
        if self.plan is None:
            return None
        due_time = frame.stamp_ns - self.plan.frame_stamp_ns >= round(
            exec_horizon * action_dt * 1e9)
        index = min(exec_horizon, len(self.plan.trajectory)) - 1
        target = self.plan.trajectory.poses[index, :3, 3]
        due_pose = float(np.linalg.norm(frame.tcp_pose[:3, 3] - target)) <= (
            self.rules.reach_distance_m)
        policy = self.rules.policy
        if (policy in ('time', 'either') and due_time) or (
                policy in ('pose', 'either') and due_pose):
            return 'horizon'
        return None

    def on_intervene(self) -> Trigger | None:
        """The button: query from the latest frame now, even while a query is out (the newer
        one pre-empts it); with no frame yet, the next frame fires."""
        if self.latest is None:
            self.armed = 'intervene'
            return None
        return 'intervene'

    def start_query(self) -> int:
        """Mark a query as submitted; returns its id (it supersedes any query still out)."""
        query = self.next_query
        self.next_query += 1
        self.in_flight = query
        self.armed = None
        return query

    def finish_query(self, query: int, plan: Plan | None, trigger: Trigger = 'start'
                     ) -> bool:
        """A query's answer (``plan``, or None if it failed) came back; False if a newer
        query superseded it (its answer is not shown). A failed query re-arms its
        ``trigger``, so the next frame tries again (e.g. once an extras stream arrives)."""
        if query != self.in_flight:
            return False
        self.in_flight = None
        if plan is not None:
            self.plan = plan
        elif self.armed is None:
            self.armed = trigger
        return True
