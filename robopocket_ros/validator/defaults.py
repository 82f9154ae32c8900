"""The default robot the validator checks against: a Flexiv Rizon 4 with a Robotiq gripper
(config/rizon4_robotiq.urdf), its IK cold-started from the home pose."""

from __future__ import annotations

import numpy.typing as npt

from robopocket_ros.kinematics import FeasibilityConfig, RobotModel
from robopocket_ros.util.paths import config_file
from robopocket_ros.validator.device import DeviceValidator

DEFAULT_URDF = 'rizon4_robotiq.urdf'
RIZON4_HOME = (0.0, -0.69813, 0.0, 1.570796, 0.0, 0.69813, 0.0)
"""The Rizon 4 home pose (rad): the IK's cold seed."""


def default_robot_model() -> RobotModel:
    """The default robot, base_link to tcp."""
    return RobotModel(config_file(DEFAULT_URDF))


def default_feasibility() -> FeasibilityConfig:
    """The validator's default kinematic thresholds, seeded at the home pose."""
    return FeasibilityConfig(seed=RIZON4_HOME)


def default_validator(device: str, robot_base: npt.ArrayLike,
                      model: RobotModel | None = None, check_tracking: bool = True
                      ) -> DeviceValidator:
    """A validator of ``device`` with the validator node's defaults, the robot at
    ``robot_base`` (4×4, world)."""
    return DeviceValidator(device, model or default_robot_model(),
                           feasibility=default_feasibility(), robot_base=robot_base,
                           check_tracking=check_tracking)
