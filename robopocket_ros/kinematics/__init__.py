"""Robot kinematics from a URDF (pinocchio): FK, DLS IK and per-frame feasibility checks."""

from robopocket_ros.kinematics.errors import KinematicsError
from robopocket_ros.kinematics.feasibility import (
    JOINT_LIMIT,
    JOINT_VELOCITY,
    NEAR_SINGULARITY,
    OUT_OF_WORKSPACE,
    SINGULARITY,
    UNREACHABLE,
    WARN_REASONS,
    FeasibilityChecker,
    FeasibilityConfig,
    KinematicCheck,
    condition_number,
)
from robopocket_ros.kinematics.ik import IkConfig, IkResult, pose_error, solve_ik
from robopocket_ros.kinematics.model import VALIDATOR_TIP, RobotModel

__all__ = [
    'JOINT_LIMIT',
    'JOINT_VELOCITY',
    'NEAR_SINGULARITY',
    'OUT_OF_WORKSPACE',
    'SINGULARITY',
    'UNREACHABLE',
    'VALIDATOR_TIP',
    'WARN_REASONS',
    'FeasibilityChecker',
    'FeasibilityConfig',
    'IkConfig',
    'IkResult',
    'KinematicCheck',
    'KinematicsError',
    'RobotModel',
    'condition_number',
    'pose_error',
    'solve_ik',
]
