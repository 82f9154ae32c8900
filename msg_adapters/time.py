"""Integer nanoseconds ↔ builtin_interfaces/Time."""

from __future__ import annotations

import operator

from builtin_interfaces.msg import Time

from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.wire.decode import time_ns

_NS = 1_000_000_000
_MAX_SEC = 2**31 - 1


def to_time_msg(stamp_ns: int) -> Time:
    """The Time of a non-negative stamp in integer nanoseconds."""
    try:
        ns = operator.index(stamp_ns)
    except TypeError as exc:
        raise AdapterError(f'stamp must be integer nanoseconds, got {stamp_ns!r}') from exc
    if ns < 0:
        raise AdapterError(f'stamp must be non-negative nanoseconds, got {ns}')
    sec, nanosec = divmod(ns, _NS)
    if sec > _MAX_SEC:
        raise AdapterError(f'stamp {ns} ns does not fit builtin_interfaces/Time (int32 sec)')
    return Time(sec=sec, nanosec=nanosec)


def from_time_msg(t: Time) -> int:
    """Integer nanoseconds of a Time; rejects negative seconds and nanosec ≥ 1e9."""
    return time_ns(t)
