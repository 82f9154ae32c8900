"""The rig package's error."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class RigError(RobopocketError):
    """A marker, an alignment or a rig setting that cannot be used."""
