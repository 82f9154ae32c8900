"""The errors of robopocket_ros.foresight."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class ProjectionError(RobopocketError):
    """Points or poses that cannot be projected."""
