"""A policy on a ROS 2 arm, without ROS: safety rules, chunk planning, the sim arm.

``policy_runner`` (nodes/policy_runner.py) and ``sim_robot`` (nodes/sim_robot.py) wire
these to topics (docs/robot.md).
"""

from robopocket_ros.robot.errors import RobotError
from robopocket_ros.robot.follower import JointTrajectoryCommand, TrajectoryFollower
from robopocket_ros.robot.gripper import GripperMapping
from robopocket_ros.robot.planner import ChunkPlan, Refusal, plan_chunk
from robopocket_ros.robot.safety import (
    BAD_PREDICTION,
    CAMERA_STALE,
    ENABLE_STALE,
    IK_FAILED,
    IK_JUMP,
    INPUTS_MISSING,
    JOINT_LIMIT,
    JOINT_VELOCITY,
    JOINTS_STALE,
    NO_MODEL,
    NOT_ENABLED,
    SINGULARITY,
    TCP_SPEED,
    WORKSPACE,
    Deadman,
    SafetyConfig,
    WorkspaceConfig,
    stale_inputs,
)
from robopocket_ros.robot.sim_arm import SimArm
from robopocket_ros.robot.topics import RobotTopics

__all__ = [
    'BAD_PREDICTION',
    'CAMERA_STALE',
    'ENABLE_STALE',
    'IK_FAILED',
    'IK_JUMP',
    'INPUTS_MISSING',
    'JOINTS_STALE',
    'JOINT_LIMIT',
    'JOINT_VELOCITY',
    'NOT_ENABLED',
    'NO_MODEL',
    'SINGULARITY',
    'TCP_SPEED',
    'WORKSPACE',
    'ChunkPlan',
    'Deadman',
    'GripperMapping',
    'JointTrajectoryCommand',
    'Refusal',
    'RobotError',
    'RobotTopics',
    'SafetyConfig',
    'SimArm',
    'TrajectoryFollower',
    'WorkspaceConfig',
    'plan_chunk',
    'stale_inputs',
]
