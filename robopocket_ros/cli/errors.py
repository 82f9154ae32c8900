"""The errors of robopocket_ros.cli."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class UsageError(RobopocketError):
    """Input a command cannot use: an argument, a missing or unusable file, a bad checkpoint
    or config (the command exits 2)."""
