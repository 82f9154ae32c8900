"""The errors of robopocket_ros.export."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class ExportError(RobopocketError):
    """An export cannot be made: a missing dependency, an existing output, bad episodes."""
