"""The errors of robopocket_ros.inference."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class InferenceError(RobopocketError):
    """The inference package's error: query rules that cannot work."""
