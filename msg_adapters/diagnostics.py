"""Frame verdicts and tracking state → diagnostic_msgs/DiagnosticStatus and DiagnosticArray.

A verdict is a status named ``<device>/frame`` with hardware_id ``<device>``, message the
comma-joined reasons (``ok`` when there are none) and key/values ``seq``, ``stamp_ns``,
``valid``, ``reasons``, ``metric.<name>`` per metric and ``joints`` (when solved). A tracking
status is named ``<device>/tracking``, its message the state, with key/values ``features``
and ``stamp_ns`` (the frame it belongs to: a DiagnosticStatus has no header). The fields are
the frame contract's (:mod:`robopocket_ros.wire.encode`), and so is the decoding
(:mod:`robopocket_ros.wire.decode`).
"""

from __future__ import annotations

from collections.abc import Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.time import to_time_msg
from robopocket_ros.wire.encode import StatusFields, tracking_fields, verdict_fields
from robopocket_ros.wire.errors import WireError


def _level_byte(level: Level) -> bytes:
    return bytes([int(level)])


def verdict_to_status(v: Verdict) -> DiagnosticStatus:
    """The DiagnosticStatus of one frame's verdict."""
    try:
        return _status(verdict_fields(v))
    except WireError as exc:
        raise AdapterError(str(exc)) from exc


def _status(fields: StatusFields) -> DiagnosticStatus:
    return DiagnosticStatus(level=_level_byte(fields.level), name=fields.name,
                            message=fields.message, hardware_id=fields.hardware_id,
                            values=[KeyValue(key=k, value=value) for k, value in fields.values])


def verdicts_to_array(verdicts: Iterable[Verdict], stamp_ns: int) -> DiagnosticArray:
    """A DiagnosticArray stamped ``stamp_ns`` with one status per verdict."""
    return DiagnosticArray(header=Header(stamp=to_time_msg(stamp_ns)),
                           status=[verdict_to_status(v) for v in verdicts])


def tracking_to_status(device: str, state: str, features: int, stamp_ns: int
                       ) -> DiagnosticStatus:
    """A ``<device>/tracking`` status of the frame at ``stamp_ns``: OK when normal, WARN
    when limited, ERROR when lost."""
    to_time_msg(stamp_ns)   # the same stamp checks as every header
    try:
        return _status(tracking_fields(device, state, features, stamp_ns))
    except WireError as exc:
        raise AdapterError(str(exc)) from exc
