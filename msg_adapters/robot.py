"""The arm side: JointTrajectory ↔ JointTrajectoryCommand, and runner events ↔ DiagnosticArray.

A JointTrajectory follows ros2_control's joint_trajectory_controller convention: joint
names, one point per waypoint with ``positions`` and ``time_from_start`` (velocities empty:
the controller interpolates), ``header.stamp`` zero for "start on receipt". A trajectory
with joint names and no points stops the controller (it holds the current position).

A runner event is a DiagnosticStatus named ``policy_runner`` (hardware_id the robot base
frame): level OK (sent), WARN (hold, stop) or ERROR (refused), message the reason (``sent``
for a sent chunk), key/values ``kind``, ``reason``, ``detail``, ``stamp_ns`` (the
observation's stamp) and the event's values.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
import numpy.typing as npt
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robopocket_ros.domain.verdict import Level
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.time import from_time_msg, to_time_msg
from robopocket_ros.robot import JointTrajectoryCommand, RobotError
from robopocket_ros.robot.runner import EventKind, RunnerEvent

STATUS_NAME = 'policy_runner'
_LEVELS: dict[str, Level] = {'sent': Level.OK, 'hold': Level.WARN, 'stop': Level.WARN,
                             'refused': Level.ERROR}


def _duration(seconds: float) -> Duration:
    ns = round(seconds * 1e9)
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def joint_trajectory_to_msg(names: Sequence[str], positions: npt.ArrayLike,
                            times_s: npt.ArrayLike, stamp_ns: int = 0) -> JointTrajectory:
    """A JointTrajectory of ``positions`` (k, n) due ``times_s`` (k,) after its start."""
    q = np.asarray(positions, dtype=np.float64)
    t = np.asarray(times_s, dtype=np.float64)
    if q.ndim != 2 or q.shape != (len(t), len(names)):
        raise AdapterError(f'{len(names)} joints and {len(t)} times need positions of shape '
                           f'({len(t)}, {len(names)}), got {q.shape}')
    if not (np.isfinite(q).all() and np.isfinite(t).all()):
        raise AdapterError('trajectory positions and times must be finite')
    msg = JointTrajectory(header=Header(stamp=to_time_msg(stamp_ns)),
                          joint_names=[str(n) for n in names])
    msg.points = [JointTrajectoryPoint(positions=row.tolist(), time_from_start=_duration(s))
                  for row, s in zip(q, t, strict=True)]
    return msg


def stop_trajectory_msg(names: Sequence[str]) -> JointTrajectory:
    """The stop command: the joint names and no points (the controller holds)."""
    return JointTrajectory(joint_names=[str(n) for n in names])


def joint_trajectory_from_msg(msg: JointTrajectory) -> JointTrajectoryCommand:
    """The command a JointTrajectory carries (positions of every point, in joint order)."""
    names = tuple(str(n) for n in msg.joint_names)
    times, rows = [], []
    for i, point in enumerate(msg.points):
        if len(point.positions) != len(names):
            raise AdapterError(f'point {i} has {len(point.positions)} positions for '
                               f'{len(names)} joints')
        times.append(point.time_from_start.sec + point.time_from_start.nanosec * 1e-9)
        rows.append(list(point.positions))
    try:
        return JointTrajectoryCommand(
            names, np.asarray(times, dtype=np.float64),
            np.asarray(rows, dtype=np.float64).reshape(len(times), len(names)),
            from_time_msg(msg.header.stamp))
    except RobotError as exc:
        raise AdapterError(f'unusable joint trajectory: {exc}') from exc


def _text(value: float | str) -> str:
    return value if isinstance(value, str) else repr(float(value))


def event_to_array(event: RunnerEvent, stamp_ns: int, hardware_id: str) -> DiagnosticArray:
    """A DiagnosticArray stamped ``stamp_ns`` holding the event's status."""
    values = [KeyValue(key='kind', value=event.kind), KeyValue(key='reason', value=event.reason),
              KeyValue(key='detail', value=event.detail),
              KeyValue(key='stamp_ns', value=str(event.stamp_ns))]
    values += [KeyValue(key=k, value=_text(v)) for k, v in event.values.items()]
    status = DiagnosticStatus(level=bytes([int(_LEVELS[event.kind])]), name=STATUS_NAME,
                              message=event.reason or event.kind, hardware_id=hardware_id,
                              values=values)
    return DiagnosticArray(header=Header(stamp=to_time_msg(stamp_ns)), status=[status])


def events_from_array(msg: DiagnosticArray) -> list[RunnerEvent]:
    """The runner events of a DiagnosticArray (statuses of other names are skipped)."""
    events = []
    for status in msg.status:
        if status.name != STATUS_NAME:
            continue
        values: dict[str, float | str] = {kv.key: kv.value for kv in status.values}
        kind = str(values.pop('kind', ''))
        if kind not in _LEVELS:
            raise AdapterError(f'runner status has kind {kind!r}, not one of {sorted(_LEVELS)}')
        events.append(RunnerEvent(cast(EventKind, kind), str(values.pop('reason', '')),
                                  str(values.pop('detail', '')),
                                  int(values.pop('stamp_ns', 0)), values))
    return events
