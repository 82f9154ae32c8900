"""QoS profiles used on the robopocket topics (docs/topics.md says which topic uses which).

Streams (images, poses, gripper, tracking, extras) are *published* reliable with a deep
keep-last history, so the dataset writer can subscribe reliable and lose nothing, while
live consumers (validator, inference) subscribe best-effort (``STREAM_SUB``), which is
compatible and never blocks them on a slow link.
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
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
