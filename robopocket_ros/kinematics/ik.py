"""Damped-least-squares inverse kinematics (Nakamura 1986), warm-started, joint-limit clamped."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from robopocket_ros.kinematics.errors import KinematicsError
from robopocket_ros.kinematics.model import FloatArray, RobotModel
from robopocket_ros.util.config_meta import setting


@dataclass(frozen=True)
class IkConfig:
    """Solver settings.

    Each iteration takes ``dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`` on the error ``e`` (position; rotation
    times ``characteristic_length``, so both rows are metres), freezes joints that the step
    would push past a limit (solving again with the others), limits the largest joint step
    to ``max_step`` rad and clamps into the joint limits. It stops when the error is within
    ``position_tolerance`` m and ``rotation_tolerance`` rad.
    """

    max_iterations: int = setting(10, 'DLS iterations per warm-started frame',
                                  range=(1, 1000))
    position_tolerance: float = setting(
        1e-4, 'the solver stops once the position error is within this (m)',
        range=(1e-7, 1.0))
    rotation_tolerance: float = setting(
        1e-3, 'the solver stops once the rotation error is within this (rad)',
        range=(1e-7, 3.2))
    damping: float = setting(1e-3, 'DLS damping λ (m)', range=(0.0, 1.0))
    characteristic_length: float = setting(
        0.4, 'length (m) scaling the rotation rows of the Jacobian and of the IK error',
        range=(1e-3, 100.0))
    max_step: float = setting(0.5, 'largest joint step of one iteration (rad)',
                              range=(1e-3, 10.0))

    def __post_init__(self) -> None:
        if self.max_iterations < 1:
            raise KinematicsError(f'max_iterations must be >= 1, got {self.max_iterations}')
        for name in ('position_tolerance', 'rotation_tolerance', 'characteristic_length',
                     'max_step'):
            if not getattr(self, name) > 0:
                raise KinematicsError(f'{name} must be > 0, got {getattr(self, name)}')
        if self.damping < 0:
            raise KinematicsError(f'damping must be >= 0, got {self.damping}')


@dataclass(frozen=True)
class IkResult:
    """A solution attempt: joints, remaining error, and the pose and Jacobian at ``q``."""

    q: FloatArray
    position_error: float
    rotation_error: float
    iterations: int
    converged: bool
    pose: FloatArray
    jacobian: FloatArray


def _norm(v: FloatArray) -> float:
    return math.sqrt(float(v @ v))


def pose_error(target: FloatArray, pose: FloatArray) -> FloatArray:
    """``[dp; dω]`` taking ``pose`` to ``target`` (both 4×4 in one frame), frame axes."""
    err = np.empty(6)
    err[:3] = target[:3, 3] - pose[:3, 3]
    err[3:] = pin.log3(target[:3, :3] @ pose[:3, :3].T)
    return err


def solve_ik(model: RobotModel, target: npt.ArrayLike, seed: npt.ArrayLike,
             config: IkConfig | None = None, max_iterations: int | None = None) -> IkResult:
    """Solve for joints putting the tip at ``target`` (4×4, base frame), starting at ``seed``."""
    c = config or IkConfig()
    goal = np.asarray(target, dtype=np.float64)
    q = model.clip(seed)
    weight = np.array([1.0, 1.0, 1.0, *(3 * [c.characteristic_length])])
    damping2 = c.damping * c.damping * np.eye(6)
    iterations = max_iterations if max_iterations is not None else c.max_iterations
    lower, upper = model.lower, model.upper
    pose, jac = model.fk_jacobian(q)
    err = pose_error(goal, pose)
    done = 0
    for done in range(1, iterations + 1):
        pos_err = _norm(err[:3])
        rot_err = _norm(err[3:])
        if pos_err <= c.position_tolerance and rot_err <= c.rotation_tolerance:
            return IkResult(q, pos_err, rot_err, done - 1, True, pose, jac)
        jw = jac * weight[:, None]
        ew = err * weight
        dq = jw.T @ np.linalg.solve(jw @ jw.T + damping2, ew)
        stepped = q + dq
        blocked = (stepped < lower) | (stepped > upper)
        if blocked.any():
            # Joints that would pass a limit stay put; the others (a 7-DoF arm has one
            # to spare) take over their share of the motion.
            jw[:, blocked] = 0.0
            dq = jw.T @ np.linalg.solve(jw @ jw.T + damping2, ew)
        biggest = float(np.abs(dq).max())
        if biggest > c.max_step:
            dq *= c.max_step / biggest
        q = np.clip(q + dq, lower, upper)
        pose, jac = model.fk_jacobian(q)
        err = pose_error(goal, pose)
    pos_err = _norm(err[:3])
    rot_err = _norm(err[3:])
    converged = pos_err <= c.position_tolerance and rot_err <= c.rotation_tolerance
    return IkResult(q, pos_err, rot_err, done, converged, pose, jac)
