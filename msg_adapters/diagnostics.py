"""Frame verdicts and tracking state ↔ diagnostic_msgs/DiagnosticStatus and DiagnosticArray.

A verdict is a status named ``<device>/frame`` with hardware_id ``<device>``, message the
comma-joined reasons (``ok`` when there are none) and key/values ``seq``, ``stamp_ns``,
``valid``, ``reasons``, ``metric.<name>`` per metric and ``joints`` (when solved).
"""

from __future__ import annotations

from collections.abc import Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

from msg_adapters import AdapterError
from msg_adapters.time import to_time_msg
from robopocket_ros.verdict import Level, Verdict

METRIC_PREFIX = 'metric.'
TRACKING_STATES: tuple[str, ...] = (
    'normal', 'limited_initializing', 'limited_relocalizing', 'limited_excessive_motion',
    'limited_insufficient_features', 'not_available',
)
"""ARKit tracking states as protocol v1 names them."""


def _level_byte(level: Level) -> bytes:
    return bytes([int(level)])


def _level_of(status: DiagnosticStatus) -> Level:
    raw = status.level
    value = raw[0] if isinstance(raw, bytes) else int(raw)
    try:
        return Level(value)
    except ValueError:
        raise AdapterError(f'diagnostic level {value} is not OK/WARN/ERROR/STALE') from None


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {str(kv.key): str(kv.value) for kv in status.values}


def _require(values: dict[str, str], key: str, name: str) -> str:
    if key not in values:
        raise AdapterError(f'diagnostic status {name!r} lacks the key {key!r}')
    return values[key]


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


def verdict_from_status(s: DiagnosticStatus) -> Verdict:
    """The verdict a ``<device>/frame`` DiagnosticStatus carries."""
    device = str(s.hardware_id)
    if s.name != f'{device}/frame':
        raise AdapterError(f'status {s.name!r} is not a frame verdict of {device!r}')
    values = _values(s)
    try:
        seq = int(_require(values, 'seq', s.name))
        stamp_ns = int(_require(values, 'stamp_ns', s.name))
        metrics = {k[len(METRIC_PREFIX):]: float(v) for k, v in values.items()
                   if k.startswith(METRIC_PREFIX)}
        joints_text = values.get('joints')
        joints = (None if joints_text is None
                  else tuple(float(q) for q in joints_text.split(',') if q))
    except ValueError as exc:
        raise AdapterError(f'status {s.name!r} has a malformed number: {exc}') from exc
    valid = _require(values, 'valid', s.name)
    if valid not in ('true', 'false'):
        raise AdapterError(f"status {s.name!r} valid must be 'true' or 'false', got {valid!r}")
    reasons = _require(values, 'reasons', s.name)
    return Verdict(device=device, seq=seq, stamp_ns=stamp_ns, valid=valid == 'true',
                   level=_level_of(s), reasons=tuple(r for r in reasons.split(',') if r),
                   metrics=metrics, joints=joints)


def verdicts_to_array(verdicts: Iterable[Verdict], stamp_ns: int) -> DiagnosticArray:
    """A DiagnosticArray stamped ``stamp_ns`` with one status per verdict."""
    return DiagnosticArray(header=Header(stamp=to_time_msg(stamp_ns)),
                           status=[verdict_to_status(v) for v in verdicts])


def verdicts_from_array(arr: DiagnosticArray) -> list[Verdict]:
    """The verdicts of a DiagnosticArray, in order."""
    return [verdict_from_status(s) for s in arr.status]


def tracking_to_status(device: str, state: str, features: int) -> DiagnosticStatus:
    """A ``<device>/tracking`` status: OK when normal, WARN when limited, ERROR when lost."""
    if state not in TRACKING_STATES:
        raise AdapterError(f'tracking state {state!r} is not one of {TRACKING_STATES}')
    if isinstance(features, bool) or not isinstance(features, int) or features < 0:
        raise AdapterError(f'feature count must be a non-negative integer, got {features!r}')
    level = (Level.OK if state == 'normal'
             else Level.ERROR if state == 'not_available' else Level.WARN)
    return DiagnosticStatus(level=_level_byte(level), name=f'{device}/tracking',
                            message=state, hardware_id=device,
                            values=[KeyValue(key='features', value=str(features))])


def tracking_from_status(s: DiagnosticStatus) -> tuple[str, int]:
    """``(state, features)`` of a ``<device>/tracking`` status."""
    if s.message not in TRACKING_STATES:
        raise AdapterError(f'tracking state {s.message!r} is not one of {TRACKING_STATES}')
    features = _require(_values(s), 'features', s.name)
    try:
        return str(s.message), int(features)
    except ValueError:
        raise AdapterError(f'tracking feature count {features!r} is not an integer') from None
