"""Decoding recorded CDR bytes without ROS: the rosbags type store, header stamps, verdicts.

Verdicts are read from ``validity`` DiagnosticArrays with the frame contract's decoder
(robopocket_ros.wire.decode), the one the live nodes use.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from rosbags.typesys import Stores, get_typestore

from robopocket_ros.dataset.errors import CdrError
from robopocket_ros.domain.verdict import Verdict
from robopocket_ros.wire.decode import recorded_verdicts

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
"""Standard Jazzy message definitions: what every recorded topic uses (no custom .msg)."""

DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
_HEADER_STAMP = struct.Struct('<iI')
_HEADER_STAMP_BE = struct.Struct('>iI')


@dataclass(frozen=True)
class RawMessage:
    """One recorded message: topic, type, log time (ns) and CDR bytes."""

    topic: str
    msgtype: str
    log_ns: int
    data: bytes


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    """The rosbags message object of CDR bytes (attribute names as in rclpy messages).

    Trailing bytes after the message are ignored: rclpy's ``serialize_message`` (Fast DDS)
    leaves up to 8 bytes of slack that rosbags' own size check would reject.
    """
    raw = bytes(data)
    if len(raw) < 4 or raw[:2] not in (b'\x00\x00', b'\x00\x01'):
        raise CdrError(f'{len(raw)} bytes are not CDR (bad encapsulation header)')
    try:
        msgdef = TYPESTORE.get_msgdef(msgtype)
        func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
        message, _ = func(raw[4:], 0, msgdef.cls, TYPESTORE)
    except Exception as exc:  # rosbags raises several exception types on bad bytes
        raise CdrError(f'cannot deserialise {len(raw)} bytes as {msgtype}: {exc}') from exc
    return message


def header_stamp_ns(data: bytes | memoryview) -> int:
    """The ``header.stamp`` of a message that starts with a std_msgs/Header, in ns.

    Reads the first 8 bytes after the CDR encapsulation header, so it works for any
    stamped type (PoseStamped, CompressedImage, JointState, DiagnosticArray, Header).
    """
    if len(data) < 12:
        raise CdrError(f'{len(data)} bytes are too short for a stamped message')
    little = bytes(data[1:2]) in (b'\x01', b'\x03')
    sec, nanosec = (_HEADER_STAMP if little else _HEADER_STAMP_BE).unpack_from(data, 4)
    return int(sec) * 1_000_000_000 + int(nanosec)


def verdicts_of_cdr(data: bytes | memoryview) -> list[Verdict]:
    """The frame verdicts of a recorded ``validity`` message."""
    return recorded_verdicts(deserialize(data, DIAGNOSTIC_ARRAY))
