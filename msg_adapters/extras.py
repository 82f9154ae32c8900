"""Extras vectors (further sensors on the handheld, sim scene state) → sensor_msgs/JointState.

An extras stream ``<name>`` of N values travels as a JointState whose header carries the
phone frame's stamp, with joints ``<name>.0`` … ``<name>.<N-1>`` and the values as
``position`` (velocity and effort empty). The header is why it is not Float32MultiArray:
consumers must match an extras vector to its frame by stamp, exactly like the gripper.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from sensor_msgs.msg import JointState

from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.gripper import joints_to_msg


def extras_names(name: str, size: int) -> list[str]:
    """The joint names of an extras stream ``name`` of ``size`` values: ``name.0`` …"""
    return [f'{name}.{i}' for i in range(size)]


def extras_to_msg(values: npt.ArrayLike, stamp_ns: int, name: str) -> JointState:
    """A JointState stamped ``stamp_ns`` of a 1-D vector of finite extras values."""
    if not name:
        raise AdapterError('extras stream name must not be empty')
    v = np.asarray(values, dtype=np.float32)
    if v.ndim != 1:
        raise AdapterError(f'extras must be a flat list of numbers, got shape {v.shape}')
    if not np.all(np.isfinite(v)):
        raise AdapterError(f'extras values must be finite, got {v.tolist()}')
    return joints_to_msg(extras_names(name, v.size), v.astype(np.float64), stamp_ns)
