"""The errors of robopocket_ros.kinematics."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class KinematicsError(RobopocketError):
    """A robot description or frame choice the kinematics cannot use."""
