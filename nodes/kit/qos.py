"""QoS profiles used on the robopocket topics (docs/topics.md says which topic uses which).

Streams (images, poses, gripper, tracking, extras) are *published* reliable with a deep
keep-last history, so the dataset writer can subscribe reliable and lose nothing, while
live consumers (validator, inference) subscribe best-effort (``STREAM_SUB``), which is
compatible and never blocks them on a slow link.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

STREAM_PUB = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Publisher side of a sensor stream: reliable so a recorder can get every message."""

STREAM_SUB = qos_profile_sensor_data
"""Live consumers of a sensor stream: best effort, keep last 5."""

RECORD_SUB = STREAM_PUB
"""The dataset writer's side of a sensor stream: reliable, deep history."""

EVENTS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Low-rate events that must arrive: episode events, intervene, validity, foresight."""

LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""Latched state: camera_info, robot_base, model version; late joiners get the last one."""

RECORD_BACKLOG = copy.copy(RECORD_SUB)
RECORD_BACKLOG.depth = 1000
"""RECORD_SUB with a reader history of 1000: 33 s of a 30 Hz stream may wait for the
executor (a burst, a busy CPU) before anything is lost (measured: depth 100 dropped 5% of
a 300-frame burst of 80 KB images; depth 1000 none)."""


def mirror(offered: Sequence[QoSProfile], reliable: QoSProfile) -> QoSProfile:
    """The profile that matches what a topic's publishers offer (the recorder subscribes
    with it, the replayer publishes with it): latched if every one is transient local, best
    effort if any one is, else ``reliable``."""
    if offered and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered):
        return LATCHED
    if any(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in offered):
        return STREAM_SUB
    return reliable


def qos_to_rosbags(profile: QoSProfile) -> Qos:
    """A publisher's offered QoS as rosbag2 metadata records it."""
    def duration(d: Any) -> QosTime:
        sec, nsec = divmod(int(d.nanoseconds), 1_000_000_000)
        return QosTime(sec, nsec)

    return Qos(QosHistory(int(profile.history)), int(profile.depth),
               QosReliability(int(profile.reliability)), QosDurability(int(profile.durability)),
               duration(profile.deadline), duration(profile.lifespan),
               QosLiveliness(int(profile.liveliness)), duration(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def qos_from_rosbags(recorded: Qos) -> QoSProfile:
    """The reliability and durability of a QoS recorded in a rosbag2 (what :func:`mirror`
    looks at)."""
    return QoSProfile(depth=max(int(recorded.depth), 1),
                      reliability=ReliabilityPolicy(recorded.reliability.value),
                      durability=DurabilityPolicy(recorded.durability.value))
