"""The frame contract's error (its own module: topics and decoders both raise it)."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class WireError(RobopocketError):
    """A topic name or ROS message that does not follow the frame contract (docs/topics.md)."""


class PartError(WireError):
    """A frame message that cannot be used: its kind (a ``wire.intake.PartKind``), why, and
    its stamp (0 where the stamp itself is unusable)."""

    def __init__(self, kind: str, reason: str, stamp_ns: int,
                 wrong_frame: bool = False) -> None:
        super().__init__(reason)
        self.kind = kind
        self.stamp_ns = stamp_ns
        self.wrong_frame = wrong_frame
        """A well-formed tcp_pose in a frame other than ``world``."""
