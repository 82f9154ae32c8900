"""The safety rules of a policy on a real arm: thresholds, reasons and the input gates.

A chunk of the policy's plan is sent only when every rule holds; otherwise the arm holds
and the reason is reported (docs/robot.md, *Safety*). The checks of a chunk itself are in
:mod:`robopocket_ros.robot.planner`; the gates here decide whether the runner may query
and move at all: a fresh enable (deadman) and fresh inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, get_args

from robopocket_ros.robot.errors import RobotError
from robopocket_ros.util.config_meta import setting

# Holds: the runner does not query or stops the chunk being executed.
NOT_ENABLED = 'not_enabled'
ENABLE_STALE = 'enable_stale'
CAMERA_STALE = 'camera_stale'
JOINTS_STALE = 'joints_stale'
NO_MODEL = 'no_model'
INPUTS_MISSING = 'inputs_missing'
# Refusals: a predicted chunk that is not sent.
WORKSPACE = 'workspace'
TCP_SPEED = 'tcp_speed'
IK_FAILED = 'ik_failed'
JOINT_LIMIT = 'joint_limit'
SINGULARITY = 'singularity'
IK_JUMP = 'ik_jump'
JOINT_VELOCITY = 'joint_velocity'
BAD_PREDICTION = 'bad_prediction'

WorkspaceShape = Literal['box', 'sphere']
WORKSPACE_SHAPES: tuple[WorkspaceShape, ...] = get_args(WorkspaceShape)


@dataclass(frozen=True)
class WorkspaceConfig:
    """Where the TCP may go, in the robot base frame: a box or a sphere."""

    shape: WorkspaceShape = setting('box', 'box or sphere')
    box_min: tuple[float, ...] = setting((0.05, -0.55, -0.01),
                                         'box: lowest corner [x, y, z] (m)')
    box_max: tuple[float, ...] = setting((1.1, 0.55, 0.6), 'box: highest corner [x, y, z] (m)')
    center: tuple[float, ...] = setting((0.0, 0.0, 0.365), 'sphere: centre [x, y, z] (m)')
    radius: float = setting(0.89, 'sphere: radius (m)', range=(0.0, 100.0))

    def __post_init__(self) -> None:
        if self.shape not in WORKSPACE_SHAPES:
            raise RobotError(f'workspace shape {self.shape!r} not in {WORKSPACE_SHAPES}')
        for name in ('box_min', 'box_max', 'center'):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) for v in value):
                raise RobotError(f'workspace {name} must be [x, y, z], got {list(value)}')
        if not all(lo < hi for lo, hi in zip(self.box_min, self.box_max, strict=True)):
            raise RobotError(f'workspace box_min {list(self.box_min)} must be below box_max '
                             f'{list(self.box_max)} on every axis')
        if not self.radius > 0:
            raise RobotError(f'workspace radius must be > 0, got {self.radius}')

    def distance_outside(self, position: tuple[float, float, float]) -> float:
        """How far (m) ``position`` lies outside the workspace (0 inside)."""
        if self.shape == 'sphere':
            return max(0.0, math.dist(position, self.center) - self.radius)
        return math.sqrt(sum(max(lo - p, 0.0, p - hi) ** 2 for p, lo, hi in
                             zip(position, self.box_min, self.box_max, strict=True)))


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the runner's safety rules (docs/robot.md, *Safety parameters*)."""

    enable_timeout_s: float = setting(
        0.5, 'the enable (std_msgs/Bool true) must be newer than this (s), or the arm holds',
        range=(0.01, 10.0))
    max_camera_age_s: float = setting(
        0.25, 'hold when the newest camera image is older than this (s; policies with an '
        'image)', range=(0.001, 10.0))
    max_joint_age_s: float = setting(
        0.25, 'hold when the newest joint state is older than this (s)', range=(0.001, 10.0))
    joint_limit_margin: float = setting(
        0.05, 'refuse a waypoint closer than this to a URDF joint limit (rad or m)',
        range=(0.0, 3.2))
    velocity_scale: float = setting(
        1.0, 'fraction of the URDF joint velocity limits a chunk may use', range=(0.001, 1.0))
    max_joint_step: float = setting(
        0.35, 'refuse a chunk whose IK solution moves a joint more than this between two '
        'waypoints (rad; an IK branch jump)', range=(1e-6, 6.3))
    max_tcp_speed: float = setting(
        1.0, 'refuse a chunk whose TCP moves faster than this (m/s)', range=(1e-4, 10.0))
    singularity_error: float = setting(
        30.0, 'refuse a waypoint whose Jacobian condition number reaches this',
        range=(1.0, 1e9))
    position_tolerance: float = setting(
        0.002, 'refuse a waypoint whose IK position residual is above this (m)',
        range=(1e-7, 1.0))
    rotation_tolerance: float = setting(
        0.02, 'refuse a waypoint whose IK rotation residual is above this (rad)',
        range=(1e-7, 3.2))
    ik_iterations: int = setting(
        50, 'DLS iterations per waypoint, warm-started from the previous one',
        range=(1, 10000))
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)

    def __post_init__(self) -> None:
        for name in ('enable_timeout_s', 'max_camera_age_s', 'max_joint_age_s',
                     'velocity_scale', 'max_joint_step', 'max_tcp_speed',
                     'position_tolerance', 'rotation_tolerance'):
            if not getattr(self, name) > 0:
                raise RobotError(f'{name} must be > 0, got {getattr(self, name)}')
        if self.joint_limit_margin < 0 or self.singularity_error < 1 or self.ik_iterations < 1:
            raise RobotError('need joint_limit_margin >= 0, singularity_error >= 1 and '
                             'ik_iterations >= 1')


class Deadman:
    """The enable: motion only while a ``true`` arrived within ``timeout_s``; ``false`` stops
    at once. Times are monotonic seconds (a button is a human's, not the robot's clock)."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._last_true: float | None = None

    def update(self, enabled: bool, now_s: float) -> None:
        """An enable message arrived."""
        self._last_true = now_s if enabled else None

    def hold_reason(self, now_s: float) -> str | None:
        """Why the arm must not move now (None: enabled)."""
        if self._last_true is None:
            return NOT_ENABLED
        if now_s - self._last_true > self.timeout_s:
            return ENABLE_STALE
        return None


def stale_inputs(now_ns: int, joints_ns: int | None, camera_ns: int | None,
                 need_camera: bool, config: SafetyConfig) -> str | None:
    """Why the inputs are too old to act on (None: fresh enough)."""
    if joints_ns is None or now_ns - joints_ns > config.max_joint_age_s * 1e9:
        return JOINTS_STALE
    if need_camera and (camera_ns is None or now_ns - camera_ns > config.max_camera_age_s * 1e9):
        return CAMERA_STALE
    return None
