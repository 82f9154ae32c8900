"""The phone bridge's errors (their own module: the server and the relay both raise them)."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class BridgeError(RobopocketError):
    """The bridge cannot run as configured (TLS files, a port it cannot listen on)."""


class RelayError(BridgeError):
    """A message from another node that cannot be relayed to a phone (logged, dropped)."""


class DeviceRefusedError(BridgeError):
    """A hello for a device name the bridge does not serve now; ``code`` is the close code."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
