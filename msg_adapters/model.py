"""Model distribution: checkpoint bytes ↔ std_msgs/UInt8MultiArray (``/model/checkpoint``).

The bytes are a whole checkpoint file (``robopocket_ros.policy.Checkpoint.to_bytes()``);
the receiver validates them (sha256, config, weight shapes) before using them.
"""

from __future__ import annotations

import array

from std_msgs.msg import UInt8MultiArray

from robopocket_ros.msg_adapters.errors import AdapterError


def checkpoint_to_msg(data: bytes) -> UInt8MultiArray:
    """A UInt8MultiArray carrying ``data`` (filled through ``array.array.frombytes``, which
    stays fast when ROS_PYTHON_CHECK_FIELDS is on)."""
    if not data:
        raise AdapterError('checkpoint bytes are empty')
    buf = array.array('B')
    buf.frombytes(data)
    msg = UInt8MultiArray()
    msg.data = buf
    return msg


def checkpoint_from_msg(msg: UInt8MultiArray) -> bytes:
    """The checkpoint bytes a UInt8MultiArray carries (from ``data_offset`` on)."""
    data = msg.data
    raw = data.tobytes() if isinstance(data, array.array) else bytes(data)
    offset = int(msg.layout.data_offset)
    if offset > len(raw):
        raise AdapterError(f'data_offset {offset} is past the {len(raw)} bytes of the message')
    return raw[offset:]
