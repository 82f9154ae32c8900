"""The errors of robopocket_ros.phone."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class PhoneClientError(RobopocketError):
    """The server refused or closed the session; ``code`` is the WebSocket close code."""

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code
