"""The errors of robopocket_ros.tracking."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class TrackingError(RobopocketError):
    """The tracking package's error: input the checks cannot judge (an unknown state)."""


class TrackingConfigError(TrackingError):
    """A tracking threshold that cannot work (negative, or clear beyond flag threshold)."""
