"""msg_adapters.image and msg_adapters.time: round trips, step padding, byte order, errors."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from sensor_msgs.msg import CompressedImage, Image
from strategies import stamps

from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.image import (
    ENCODINGS,
    compressed_to_msg,
    image_from_msg,
    image_to_msg,
)
from robopocket_ros.msg_adapters.time import from_time_msg, to_time_msg
from robopocket_ros.wire.decode import jpeg_of
from robopocket_ros.wire.errors import WireError

SETTINGS = settings(deadline=None, max_examples=40)


@st.composite
def images(draw: st.DrawFn) -> tuple[str, np.ndarray]:
    encoding = draw(st.sampled_from(sorted(ENCODINGS)))
    dtype, channels = ENCODINGS[encoding]
    h, w = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    shape = (h, w) if channels == 1 else (h, w, channels)
    return encoding, draw(hnp.arrays(dtype, shape))


@SETTINGS
@given(stamps)
def test_time_round_trips(stamp_ns: int) -> None:
    msg = to_time_msg(stamp_ns)
    assert 0 <= msg.nanosec < 10**9
    assert from_time_msg(msg) == stamp_ns


def test_time_splits_seconds_and_nanoseconds() -> None:
    msg = to_time_msg(1_700_000_000_123_456_789)
    assert (msg.sec, msg.nanosec) == (1_700_000_000, 123_456_789)


@pytest.mark.parametrize('stamp', [-1, 2**31 * 10**9, 1.5, '10'])
def test_unrepresentable_stamps_rejected(stamp: object) -> None:
    with pytest.raises(AdapterError, match='stamp'):
        to_time_msg(stamp)  # type: ignore[arg-type]


def test_time_with_negative_seconds_rejected() -> None:
    with pytest.raises(WireError, match='negative seconds'):
        from_time_msg(Time(sec=-1, nanosec=0))


@SETTINGS
@given(images(), stamps, st.text(max_size=8))
def test_image_round_trips(image: tuple[str, np.ndarray], stamp_ns: int, frame: str) -> None:
    encoding, array = image
    msg = image_to_msg(array, encoding, stamp_ns, frame)
    assert (msg.height, msg.width, msg.encoding) == (array.shape[0], array.shape[1], encoding)
    assert msg.step == array.shape[1] * array.itemsize * (array.shape[2] if array.ndim == 3
                                                          else 1)
    assert from_time_msg(msg.header.stamp) == stamp_ns and msg.header.frame_id == frame
    back = image_from_msg(msg)
    assert back.dtype == array.dtype
    np.testing.assert_array_equal(back, array)


@SETTINGS
@given(images(), st.integers(1, 9))
def test_row_padding_is_skipped(image: tuple[str, np.ndarray], pad: int) -> None:
    encoding, array = image
    msg = image_to_msg(array, encoding)
    rows = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)
    padded = np.concatenate([rows, np.full((msg.height, pad), 0xAB, np.uint8)], axis=1)
    msg.step += pad
    msg.data = padded.tobytes()
    np.testing.assert_array_equal(image_from_msg(msg), array)


def test_big_endian_16uc1_is_swapped() -> None:
    depth = np.array([[1, 258], [4096, 65535]], dtype=np.uint16)
    msg = Image(height=2, width=2, encoding='16UC1', is_bigendian=1, step=4)
    msg.data = depth.astype('>u2').tobytes()
    back = image_from_msg(msg)
    assert back.dtype == np.uint16
    np.testing.assert_array_equal(back, depth)


def test_unpadded_native_image_is_a_view_of_the_message() -> None:
    msg = image_to_msg(np.zeros((2, 3, 3), np.uint8), 'rgb8')
    back = image_from_msg(msg)
    assert np.shares_memory(back, np.frombuffer(msg.data, np.uint8))


@pytest.mark.parametrize(('array', 'encoding', 'match'), [
    (np.zeros((4, 4, 3), np.uint8), 'yuv422', 'not supported'),
    (np.zeros((4, 4, 3), np.float32), 'rgb8', 'needs a uint8 array'),
    (np.zeros((4, 4), np.uint8), 'rgb8', r'shape \(H, W, 3\)'),
    (np.zeros((4, 4, 3), np.uint8), 'rgba8', r'shape \(H, W, 4\)'),
    (np.zeros((4, 4, 2), np.uint16), '16UC1', r'shape \(H, W\) or'),
])
def test_inconsistent_image_input_rejected(array: np.ndarray, encoding: str, match: str) -> None:
    with pytest.raises(AdapterError, match=match):
        image_to_msg(array, encoding)


def test_image_with_short_step_rejected() -> None:
    msg = Image(height=2, width=4, encoding='rgb8', step=10, data=bytes(20))
    with pytest.raises(AdapterError, match='shorter than a row'):
        image_from_msg(msg)


def test_image_with_truncated_data_rejected() -> None:
    msg = Image(height=2, width=4, encoding='mono8', step=4, data=bytes(7))
    with pytest.raises(AdapterError, match='expected step × height'):
        image_from_msg(msg)


@SETTINGS
@given(hnp.arrays(np.uint8, st.tuples(st.integers(8, 24), st.integers(8, 24), st.just(3))),
       stamps)
def test_jpeg_round_trips(rgb: np.ndarray, stamp_ns: int) -> None:
    jpeg = encode_jpeg(rgb)
    msg = compressed_to_msg(jpeg, stamp_ns, 'pocket/camera_optical')
    assert msg.format == 'jpeg'
    assert msg.header.frame_id == 'pocket/camera_optical'
    assert from_time_msg(msg.header.stamp) == stamp_ns
    assert jpeg_of(msg)[0] == jpeg


def test_non_jpeg_bytes_rejected() -> None:
    with pytest.raises(AdapterError, match='not JPEG'):
        compressed_to_msg(b'\x89PNG\r\n\x1a\n')


def test_compressed_image_in_another_format_rejected() -> None:
    msg = CompressedImage(format='png', data=b'\x89PNG')
    with pytest.raises(WireError, match="is not 'jpeg'"):
        jpeg_of(msg)


def test_compressed_image_claiming_jpeg_with_other_bytes_rejected() -> None:
    msg = CompressedImage(format='jpeg', data=b'\x00\x01\x02\x03')
    with pytest.raises(WireError, match='its data is not JPEG'):
        jpeg_of(msg)


def test_single_channel_image_with_channel_axis_is_accepted() -> None:
    mono = np.arange(12, dtype=np.uint8).reshape(3, 4, 1)
    np.testing.assert_array_equal(image_from_msg(image_to_msg(mono, 'mono8')), mono[:, :, 0])


def test_non_contiguous_array_is_packed_row_major() -> None:
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    bgr_view = rgb[:, :, ::-1]
    np.testing.assert_array_equal(image_from_msg(image_to_msg(bgr_view, 'bgr8')), bgr_view)
