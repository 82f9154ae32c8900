"""The frame contract's error (its own module: topics and decoders both raise it)."""

from __future__ import annotations

from robopocket_ros.errors import RobopocketError


class WireError(RobopocketError):
    """A topic name or ROS message that does not follow the frame contract (docs/topics.md)."""
