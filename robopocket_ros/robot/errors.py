"""The errors of robopocket_ros.robot."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class RobotError(RobopocketError):
    """The robot package's error: safety settings, trajectories or a sim arm it cannot use."""
