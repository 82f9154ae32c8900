"""Frame verdicts and tracking state → diagnostic_msgs/DiagnosticStatus and DiagnosticArray.

A verdict is a status named ``<device>/frame`` with hardware_id ``<device>``, message the
comma-joined reasons (``ok`` when there are none) and key/values ``seq``, ``stamp_ns``,
``valid``, ``reasons``, ``metric.<name>`` per metric and ``joints`` (when solved). A tracking
status is named ``<device>/tracking``, its message the state, with key/values ``features``
and ``stamp_ns`` (the frame it belongs to: a DiagnosticStatus has no header). Decoding is
the frame contract's (:mod:`robopocket_ros.wire.decode`).
"""

from __future__ import annotations

from collections.abc import Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.time import to_time_msg
from robopocket_ros.wire.decode import (
    FEATURES_KEY,
    METRIC_PREFIX,
    TRACKING_STAMP_KEY,
)
from robopocket_ros.wire.topics import TRACKING_STATES


def _level_byte(level: Level) -> bytes:
    return bytes([int(level)])


def verdict_to_status(v: Verdict) -> DiagnosticStatus:
    """The DiagnosticStatus of one frame's verdict."""
    for reason in v.reasons:
        if not reason or ',' in reason:
            raise AdapterError(f'verdict reason {reason!r} must be non-empty and comma-free')
    reasons = ','.join(v.reasons)
    values = [KeyValue(key='seq', value=str(v.seq)),
              KeyValue(key='stamp_ns', value=str(v.stamp_ns)),
              KeyValue(key='valid', value='true' if v.valid else 'false'),
              KeyValue(key='reasons', value=reasons)]
    values += [KeyValue(key=METRIC_PREFIX + name, value=repr(float(value)))
               for name, value in v.metrics.items()]
    if v.joints is not None:
        values.append(KeyValue(key='joints', value=','.join(repr(float(q)) for q in v.joints)))
    return DiagnosticStatus(level=_level_byte(v.level), name=f'{v.device}/frame',
                            message=reasons or 'ok', hardware_id=v.device, values=values)


def verdicts_to_array(verdicts: Iterable[Verdict], stamp_ns: int) -> DiagnosticArray:
    """A DiagnosticArray stamped ``stamp_ns`` with one status per verdict."""
    return DiagnosticArray(header=Header(stamp=to_time_msg(stamp_ns)),
                           status=[verdict_to_status(v) for v in verdicts])


def tracking_to_status(device: str, state: str, features: int, stamp_ns: int
                       ) -> DiagnosticStatus:
    """A ``<device>/tracking`` status of the frame at ``stamp_ns``: OK when normal, WARN
    when limited, ERROR when lost."""
    if state not in TRACKING_STATES:
        raise AdapterError(f'tracking state {state!r} is not one of {TRACKING_STATES}')
    if isinstance(features, bool) or not isinstance(features, int) or features < 0:
        raise AdapterError(f'feature count must be a non-negative integer, got {features!r}')
    to_time_msg(stamp_ns)   # the same stamp checks as every header
    level = (Level.OK if state == 'normal'
             else Level.ERROR if state == 'not_available' else Level.WARN)
    return DiagnosticStatus(level=_level_byte(level), name=f'{device}/tracking',
                            message=state, hardware_id=device,
                            values=[KeyValue(key=FEATURES_KEY, value=str(features)),
                                    KeyValue(key=TRACKING_STAMP_KEY, value=str(stamp_ns))])
