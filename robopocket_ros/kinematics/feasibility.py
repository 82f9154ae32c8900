"""Per-frame kinematic feasibility of a TCP pose stream for one robot (one device).

In order, per frame: the workspace sphere (cheap, skips IK when the pose is outside), the
IK residual (warm-started from the previous frame's solution, retried from the seed when
that fails), joint limits with a margin, the Jacobian condition number (singularity) and
the joint velocities implied by consecutive solutions at the data rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.verdict import CheckResult, Level
from robopocket_ros.kinematics.errors import KinematicsError
from robopocket_ros.kinematics.ik import IkConfig, IkResult, solve_ik
from robopocket_ros.kinematics.model import FloatArray, RobotModel
from robopocket_ros.util.config_meta import setting

OUT_OF_WORKSPACE = 'out_of_workspace'
UNREACHABLE = 'unreachable'
JOINT_LIMIT = 'joint_limit'
SINGULARITY = 'singularity'
NEAR_SINGULARITY = 'near_singularity'
JOINT_VELOCITY = 'joint_velocity'

WARN_REASONS = frozenset({NEAR_SINGULARITY})
"""Reasons that warn but keep the frame valid; every other kinematic reason invalidates it."""


@dataclass(frozen=True)
class FeasibilityConfig:
    """Thresholds of the kinematic checks (docs/validator.md explains each one)."""

    workspace_center: tuple[float, float, float] = setting(
        (0.0, 0.0, 0.365), 'centre of the reach sphere in the base frame [x, y, z] (m)')
    workspace_radius: float = setting(
        0.89, 'reach sphere radius (m) for workspace_frame; 0 disables', range=(0.0, 100.0))
    workspace_frame: str = setting('flange', 'frame whose origin must lie in the reach sphere')
    position_tolerance: float = setting(
        0.005, 'IK position residual above which a pose is unreachable (m)',
        range=(1e-5, 1.0))
    rotation_tolerance: float = setting(
        0.035, 'IK rotation residual above which a pose is unreachable (rad)',
        range=(1e-5, 3.2))
    joint_limit_margin: float = setting(
        0.1, 'distance to a joint limit that is flagged (rad or m)', range=(0.0, 3.2))
    singularity_warn: float = setting(
        17.0, 'Jacobian condition number that warns (near_singularity)', range=(1.0, 1e9))
    singularity_error: float = setting(
        30.0, 'Jacobian condition number that invalidates (singularity)', range=(1.0, 1e9))
    velocity_scale: float = setting(
        1.0, 'fraction of the URDF joint velocity limits that consecutive solutions may use',
        range=(0.01, 10.0))
    max_velocity_dt_s: float = setting(
        0.2, 'joint velocities are not checked across a longer stamp gap (s)',
        range=(0.001, 60.0))
    cold_iterations: int = setting(
        100, 'DLS iterations from the seed (first frame, or retry)', range=(1, 10000))
    cold_retry_every: int = setting(
        10, 'while a pose stays unreachable, retry from the seed every this many frames',
        range=(1, 10000))
    seed: tuple[float, ...] = setting((), 'joints a cold IK solve starts from (rad); '
                                      'empty: zeros')
    ik: IkConfig = field(default_factory=IkConfig)

    def __post_init__(self) -> None:
        if len(self.workspace_center) != 3:
            raise KinematicsError(
                f'workspace_center must be [x, y, z], got {list(self.workspace_center)}')
        for name in ('position_tolerance', 'rotation_tolerance', 'velocity_scale',
                     'max_velocity_dt_s'):
            if not getattr(self, name) > 0:
                raise KinematicsError(f'{name} must be > 0, got {getattr(self, name)}')
        if self.joint_limit_margin < 0:
            raise KinematicsError(
                f'joint_limit_margin must be >= 0, got {self.joint_limit_margin}')
        if not 1 <= self.singularity_warn <= self.singularity_error:
            raise KinematicsError(
                'need 1 <= singularity_warn <= singularity_error, got '
                f'{self.singularity_warn} and {self.singularity_error}')
        if self.cold_iterations < 1 or self.cold_retry_every < 1:
            raise KinematicsError(
                'need cold_iterations >= 1 and cold_retry_every >= 1, got '
                f'{self.cold_iterations} and {self.cold_retry_every}')


@dataclass(frozen=True)
class KinematicCheck:
    """The kinematic part of a frame's verdict and the joint solution (None if not solved)."""

    result: CheckResult
    joints: tuple[float, ...] | None


def condition_number(jacobian: FloatArray, characteristic_length: float) -> float:
    """σmax/σmin of the Jacobian with its angular rows scaled by ``characteristic_length``."""
    scaled = jacobian.copy()
    scaled[3:] *= characteristic_length
    # Singular values are the square roots of the eigenvalues of J Jᵀ (6×6, cheaper).
    eig = np.linalg.eigvalsh(scaled @ scaled.T)
    return float('inf') if eig[0] <= 0 else math.sqrt(float(eig[-1] / eig[0]))


class FeasibilityChecker:
    """Stateful kinematic checks for one device: keeps the previous solution as warm start."""

    def __init__(self, model: RobotModel, config: FeasibilityConfig | None = None) -> None:
        self.model = model
        self.config = c = config or FeasibilityConfig()
        if c.seed and len(c.seed) != model.nq:
            raise KinematicsError(
                f'seed has {len(c.seed)} joints, the chain {model.joint_names} has {model.nq}')
        self._seed = model.clip(np.asarray(c.seed, dtype=np.float64) if c.seed
                                else np.zeros(model.nq))
        self._center = np.asarray(c.workspace_center, dtype=np.float64)
        self._ws_offset_inv = (np.linalg.inv(model.fixed_offset(c.workspace_frame))
                               if c.workspace_radius > 0 else np.eye(4))
        self._velocity_limit = model.velocity_limit * c.velocity_scale
        self.reset()

    def reset(self) -> None:
        """Forget the warm start (a new episode, a moved robot base)."""
        self._last_q: FloatArray | None = None
        self._last_stamp_ns: int | None = None
        self._attempt: FloatArray | None = None
        self._failures = 0

    @property
    def seed(self) -> FloatArray:
        """The joints a cold solve starts from."""
        return self._seed.copy()

    def check(self, target: npt.ArrayLike, stamp_ns: int) -> KinematicCheck:
        """Check one frame: the TCP pose (4×4) in the robot base frame, and its stamp."""
        c = self.config
        goal = np.asarray(target, dtype=np.float64)
        metrics: dict[str, float] = {}
        if c.workspace_radius > 0:
            point = (goal @ self._ws_offset_inv)[:3, 3]
            distance = float(np.linalg.norm(point - self._center))
            metrics['workspace_distance'] = distance
            if distance > c.workspace_radius:
                return KinematicCheck(CheckResult(Level.ERROR, (OUT_OF_WORKSPACE,), metrics),
                                      None)

        ik = self._solve(goal)
        reasons: list[str] = []
        metrics['ik_position_error'] = ik.position_error
        metrics['ik_rotation_error'] = ik.rotation_error
        metrics['ik_iterations'] = float(ik.iterations)
        reachable = self._reached(ik)
        if not reachable:
            reasons.append(UNREACHABLE)

        q = ik.q
        limit_distance = float(np.minimum(q - self.model.lower, self.model.upper - q).min())
        metrics['joint_limit_distance'] = limit_distance
        if limit_distance < c.joint_limit_margin:
            reasons.append(JOINT_LIMIT)

        kappa = condition_number(ik.jacobian, c.ik.characteristic_length)
        metrics['condition_number'] = kappa
        if kappa >= c.singularity_error:
            reasons.append(SINGULARITY)
        elif kappa >= c.singularity_warn:
            reasons.append(NEAR_SINGULARITY)

        if reachable:
            if self._last_q is not None and self._last_stamp_ns is not None:
                dt = (stamp_ns - self._last_stamp_ns) * 1e-9
                if 0 < dt <= c.max_velocity_dt_s:
                    ratio = float((np.abs(q - self._last_q) / self._velocity_limit).max()) / dt
                    metrics['joint_velocity_ratio'] = ratio
                    if ratio > 1.0:
                        reasons.append(JOINT_VELOCITY)
            self._last_q = q
            self._last_stamp_ns = stamp_ns

        level = Level.OK
        for reason in reasons:
            level = max(level, Level.WARN if reason in WARN_REASONS else Level.ERROR)
        return KinematicCheck(CheckResult(level, tuple(reasons), metrics), tuple(q.tolist()))

    def _solve(self, goal: FloatArray) -> IkResult:
        """Warm start from the last solution (or attempt); when that fails, retry from the seed.

        While a pose stays unreachable the costly cold retry runs on the first failing frame
        and then every ``cold_retry_every`` frames, so a stream that stays out of reach does
        not cost ``cold_iterations`` per frame.
        """
        c = self.config
        retry = self._failures % c.cold_retry_every == 0
        warm = self._last_q if self._last_q is not None else self._attempt
        if warm is None or (self._last_q is None and retry):
            result = solve_ik(self.model, goal, self._seed, c.ik, c.cold_iterations)
        else:
            result = solve_ik(self.model, goal, warm, c.ik)
            if not self._reached(result) and retry:
                cold = solve_ik(self.model, goal, self._seed, c.ik, c.cold_iterations)
                result = cold if _score(cold) < _score(result) else result
        self._failures = 0 if self._reached(result) else self._failures + 1
        self._attempt = result.q
        return result

    def _reached(self, ik: IkResult) -> bool:
        return (ik.position_error <= self.config.position_tolerance
                and ik.rotation_error <= self.config.rotation_tolerance)


def _score(ik: IkResult) -> float:
    return ik.position_error + 0.1 * ik.rotation_error

