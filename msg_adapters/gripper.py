"""Gripper width and joint vectors → sensor_msgs/JointState (decoding: wire.decode)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.time import to_time_msg
from robopocket_ros.wire.topics import GRIPPER_JOINT


def gripper_to_msg(width: float, stamp_ns: int, frame_id: str = '') -> JointState:
    """A JointState with the single joint ``gripper_width`` at ``width`` metres."""
    value = float(width)
    if not math.isfinite(value):
        raise AdapterError(f'gripper width must be a finite number of metres, got {width!r}')
    return JointState(header=Header(stamp=to_time_msg(stamp_ns), frame_id=frame_id),
                      name=[GRIPPER_JOINT], position=[value])


def joints_to_msg(
    names: Sequence[str], positions: npt.ArrayLike, stamp_ns: int
) -> JointState:
    """A JointState of named joint positions (radians or metres), one per name."""
    names = [str(n) for n in names]
    values = np.asarray(positions, dtype=np.float64)
    if values.shape != (len(names),):
        raise AdapterError(
            f'{len(names)} joint names but positions of shape {values.shape}'
        )
    if len(set(names)) != len(names):
        raise AdapterError(f'joint names must be unique, got {names}')
    if not np.all(np.isfinite(values)):
        raise AdapterError(f'joint positions must be finite, got {values.tolist()}')
    return JointState(header=Header(stamp=to_time_msg(stamp_ns)), name=names,
                      position=values.tolist())
