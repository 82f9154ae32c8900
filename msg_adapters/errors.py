"""The errors of robopocket_ros.msg_adapters."""

from __future__ import annotations

from robopocket_ros.wire.errors import WireError


class AdapterError(WireError):
    """A value or message that cannot be converted: says which field is wrong and why."""
