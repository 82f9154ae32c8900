"""Extras vectors (further sensors on the handheld, sim scene state) ↔ Float32MultiArray."""

from __future__ import annotations

import array

import numpy as np
import numpy.typing as npt
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, MultiArrayLayout

from msg_adapters import AdapterError


def extras_to_msg(values: npt.ArrayLike) -> Float32MultiArray:
    """A Float32MultiArray of a 1-D vector of finite values (one dimension, label ``values``)."""
    v = np.asarray(values, dtype=np.float32)
    if v.ndim != 1:
        raise AdapterError(f'extras must be a flat list of numbers, got shape {v.shape}')
    if not np.all(np.isfinite(v)):
        raise AdapterError(f'extras values must be finite, got {v.tolist()}')
    layout = MultiArrayLayout(
        dim=[MultiArrayDimension(label='values', size=v.size, stride=v.size)], data_offset=0)
    buf = array.array('f')
    buf.frombytes(v.tobytes())
    return Float32MultiArray(layout=layout, data=buf)


def extras_from_msg(msg: Float32MultiArray) -> npt.NDArray[np.float32]:
    """The values of a Float32MultiArray as a flat float32 array (from ``data_offset`` on)."""
    offset = int(msg.layout.data_offset)
    if offset > len(msg.data):
        raise AdapterError(
            f'extras data_offset {offset} is past the end of {len(msg.data)} values'
        )
    values = np.array(msg.data[offset:], dtype=np.float32)
    if not np.all(np.isfinite(values)):
        raise AdapterError(f'extras values must be finite, got {values.tolist()}')
    return values
