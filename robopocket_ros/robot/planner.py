"""From a predicted chunk to joint waypoints: IK per waypoint and the safety checks.

The chunk's TCP poses (robot base frame) are solved one after the other with the
validator's damped-least-squares IK, each warm-started from the previous solution and the
first from the measured joints. Every waypoint must lie in the workspace, keep the TCP
speed, be reached (IK residual), keep off the joint limits and singularities, and move the
joints neither in a jump nor faster than the velocity limits allow. The first failure
refuses the whole chunk: nothing is ever clamped into range.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robopocket_ros.kinematics import IkConfig, RobotModel, condition_number, solve_ik
from robopocket_ros.robot.safety import (
    BAD_PREDICTION,
    IK_FAILED,
    IK_JUMP,
    JOINT_LIMIT,
    JOINT_VELOCITY,
    SINGULARITY,
    TCP_SPEED,
    WORKSPACE,
    SafetyConfig,
)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ChunkPlan:
    """Joint waypoints of a chunk: waypoint i is due ``times_s[i]`` after the chunk starts."""

    joints: FloatArray          # (k, n)
    tcp: FloatArray             # (k, 4, 4) base frame, the FK of ``joints``
    widths: FloatArray          # (k,) metres
    times_s: FloatArray         # (k,)


@dataclass(frozen=True)
class Refusal:
    """Why a chunk is not sent: the rule, the waypoint that broke it and a readable detail."""

    reason: str
    waypoint: int
    detail: str
    metrics: dict[str, float] = field(default_factory=dict)


def plan_chunk(model: RobotModel, ik: IkConfig, safety: SafetyConfig, q_measured: npt.ArrayLike,
               poses: npt.ArrayLike, widths: npt.ArrayLike, dt: float) -> ChunkPlan | Refusal:
    """Solve and check ``poses`` (k, 4, 4 in the base frame), ``dt`` seconds apart, the
    first one ``dt`` after now; returns the plan or the first rule it breaks."""
    targets = np.asarray(poses, dtype=np.float64)
    grip = np.asarray(widths, dtype=np.float64)
    q_prev = np.asarray(q_measured, dtype=np.float64)
    if (targets.ndim != 3 or targets.shape[1:] != (4, 4) or grip.shape != targets.shape[:1]
            or not np.isfinite(targets).all() or not np.isfinite(grip).all()):
        return Refusal(BAD_PREDICTION, 0, f'chunk of poses {targets.shape} and widths '
                       f'{grip.shape} is not (k, 4, 4) and (k,) finite values')
    if q_prev.shape != (model.nq,):
        return Refusal(BAD_PREDICTION, 0, f'{q_prev.size} measured joints for a chain of '
                       f'{model.nq}')
    p_prev = model.fk(q_prev)[:3, 3]
    velocity_limit = model.velocity_limit * safety.velocity_scale
    joints, tcp = [], []
    for i, target in enumerate(targets):
        position = target[:3, 3]
        outside = safety.workspace.distance_outside(
            (float(position[0]), float(position[1]), float(position[2])))
        if outside > 0:
            return Refusal(WORKSPACE, i, f'TCP {np.round(position, 3).tolist()} m is '
                           f'{outside:.3f} m outside the {safety.workspace.shape}',
                           {'outside_m': outside})
        speed = float(np.linalg.norm(position - p_prev)) / dt
        if speed > safety.max_tcp_speed:
            return Refusal(TCP_SPEED, i, f'TCP speed {speed:.3f} m/s > '
                           f'{safety.max_tcp_speed} m/s', {'tcp_speed': speed})
        result = solve_ik(model, target, q_prev, ik, safety.ik_iterations)
        if (result.position_error > safety.position_tolerance
                or result.rotation_error > safety.rotation_tolerance):
            return Refusal(IK_FAILED, i, f'IK residual {result.position_error * 1e3:.2f} mm, '
                           f'{np.degrees(result.rotation_error):.2f}°',
                           {'ik_position_error': result.position_error,
                            'ik_rotation_error': result.rotation_error})
        q = result.q
        margin = np.minimum(q - model.lower, model.upper - q)
        worst = int(np.argmin(margin))
        if margin[worst] < safety.joint_limit_margin:
            return Refusal(JOINT_LIMIT, i, f'{model.joint_names[worst]} at {q[worst]:.3f} is '
                           f'{margin[worst]:.3f} from its limit',
                           {'joint_limit_distance': float(margin[worst])})
        kappa = condition_number(result.jacobian, ik.characteristic_length)
        if kappa >= safety.singularity_error:
            return Refusal(SINGULARITY, i, f'condition number {kappa:.1f} >= '
                           f'{safety.singularity_error}', {'condition_number': kappa})
        step = np.abs(q - q_prev)
        worst = int(np.argmax(step))
        if step[worst] > safety.max_joint_step:
            return Refusal(IK_JUMP, i, f'{model.joint_names[worst]} would jump '
                           f'{step[worst]:.3f} rad', {'joint_step': float(step[worst])})
        ratio = step / (velocity_limit * dt)
        worst = int(np.argmax(ratio))
        if ratio[worst] > 1.0:
            return Refusal(JOINT_VELOCITY, i, f'{model.joint_names[worst]} at '
                           f'{step[worst] / dt:.3f} rad/s > {velocity_limit[worst]:.3f} rad/s',
                           {'joint_velocity_ratio': float(ratio[worst])})
        joints.append(q)
        tcp.append(result.pose)
        q_prev, p_prev = q, result.pose[:3, 3]
    return ChunkPlan(joints=np.stack(joints), tcp=np.stack(tcp), widths=grip,
                     times_s=dt * np.arange(1, len(targets) + 1, dtype=np.float64))
