"""The errors of robopocket_ros.demo."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class DemoError(RobopocketError):
    """The demo cannot start or a phase failed; the message says what to do."""
