"""The errors of robopocket_ros.sim."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class SimError(RobopocketError):
    """A simulation input that cannot be used (bad pose, impossible layout, bad config)."""
