"""The errors of robopocket_ros.geometry."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class GeometryError(RobopocketError):
    """A pose or rotation that cannot be used: NaN, infinite, zero-norm or wrong shape."""
