"""numpy ↔ sensor_msgs/Image (rgb8, bgr8, rgba8, mono8, 16UC1) and JPEG → CompressedImage.

No cv_bridge: an Image is filled with ``array.tobytes()`` and read with ``np.frombuffer``
(zero copy when rows are unpadded and the byte order is native).
"""

from __future__ import annotations

import sys

import numpy as np
import numpy.typing as npt
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.time import to_time_msg
from robopocket_ros.wire.decode import JPEG_MAGIC

ENCODINGS: dict[str, tuple[np.dtype[np.generic], int]] = {
    'rgb8': (np.dtype(np.uint8), 3),
    'bgr8': (np.dtype(np.uint8), 3),
    'rgba8': (np.dtype(np.uint8), 4),
    'mono8': (np.dtype(np.uint8), 1),
    '16UC1': (np.dtype(np.uint16), 1),
}
"""Supported encodings: element type and channel count."""

_NATIVE_BIG_ENDIAN = sys.byteorder == 'big'


def _header(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=to_time_msg(stamp_ns), frame_id=frame_id)


def _layout(encoding: str) -> tuple[np.dtype[np.generic], int]:
    try:
        return ENCODINGS[encoding]
    except KeyError:
        raise AdapterError(
            f'image encoding {encoding!r} is not supported; use one of {sorted(ENCODINGS)}'
        ) from None


def image_to_msg(
    array: npt.NDArray[np.generic], encoding: str, stamp_ns: int = 0, frame_id: str = ''
) -> Image:
    """An Image of an (H, W, C) or (H, W) array whose dtype and channels match ``encoding``."""
    dtype, channels = _layout(encoding)
    a = np.asarray(array)
    if a.dtype != dtype:
        raise AdapterError(f'{encoding} needs a {dtype} array, got {a.dtype}')
    shape_ok = (a.ndim == 2 and channels == 1) or (a.ndim == 3 and a.shape[2] == channels)
    if not shape_ok:
        want = '(H, W) or (H, W, 1)' if channels == 1 else f'(H, W, {channels})'
        raise AdapterError(f'{encoding} needs an array of shape {want}, got {a.shape}')
    height, width = a.shape[:2]
    msg = Image(header=_header(stamp_ns, frame_id), height=height, width=width,
                encoding=encoding, is_bigendian=int(_NATIVE_BIG_ENDIAN),
                step=width * channels * dtype.itemsize)
    msg.data = a.tobytes()
    return msg


def image_from_msg(msg: Image) -> npt.NDArray[np.generic]:
    """The pixels of an Image as (H, W, C), or (H, W) for single-channel encodings.

    Row padding (``step`` larger than a row) is skipped and a foreign byte order swapped.
    When neither applies the array is a view of ``msg.data`` (no copy).
    """
    dtype, channels = _layout(msg.encoding)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row = width * channels * dtype.itemsize
    if step < row:
        raise AdapterError(
            f'{msg.encoding} image step {step} is shorter than a row of {width} px ({row} bytes)'
        )
    if len(msg.data) != step * height:
        raise AdapterError(
            f'image data has {len(msg.data)} bytes, expected step × height = '
            f'{step} × {height} = {step * height}'
        )
    raw = np.frombuffer(msg.data, dtype=np.uint8)
    if step != row:
        raw = np.ascontiguousarray(raw.reshape(height, step)[:, :row])
    pixels: npt.NDArray[np.generic] = raw
    if dtype.itemsize > 1:
        big = bool(msg.is_bigendian)
        pixels = raw.view(dtype.newbyteorder('>' if big else '<'))
        if big != _NATIVE_BIG_ENDIAN:
            pixels = pixels.astype(dtype)
    shape = (height, width) if channels == 1 else (height, width, channels)
    return pixels.reshape(shape)


def compressed_to_msg(jpeg: bytes, stamp_ns: int = 0, frame_id: str = '') -> CompressedImage:
    """A CompressedImage (format ``jpeg``) of JPEG bytes; rejects data that is not JPEG."""
    if bytes(jpeg[:3]) != JPEG_MAGIC:
        raise AdapterError(
            f'image is not JPEG (first bytes {bytes(jpeg[:4]).hex()}, expected ffd8ff…)'
        )
    msg = CompressedImage(header=_header(stamp_ns, frame_id), format='jpeg')
    msg.data = bytes(jpeg)
    return msg
