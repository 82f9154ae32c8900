"""msg_adapters.camera: CameraModel ↔ CameraInfo."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo
from strategies import stamps

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.msg_adapters.camera import camera_info_to_msg
from robopocket_ros.msg_adapters.time import from_time_msg
from robopocket_ros.wire.decode import camera_of
from robopocket_ros.wire.errors import WireError

SETTINGS = settings(deadline=None, max_examples=60)
coeff = st.floats(min_value=-1.0, max_value=1.0)


@st.composite
def cameras(draw: st.DrawFn) -> CameraModel:
    kind = draw(st.sampled_from(['fisheye', 'pinhole']))
    n = 4 if kind == 'fisheye' else draw(st.sampled_from([0, 4, 5, 8]))
    return CameraModel(
        model=kind, width=draw(st.integers(1, 4096)), height=draw(st.integers(1, 4096)),
        fx=draw(st.floats(1.0, 5000.0)), fy=draw(st.floats(1.0, 5000.0)),
        cx=draw(st.floats(0.0, 4096.0)), cy=draw(st.floats(0.0, 4096.0)),
        distortion=tuple(draw(st.lists(coeff, min_size=n, max_size=n))))


@SETTINGS
@given(cameras(), stamps)
def test_camera_info_round_trips(model: CameraModel, stamp_ns: int) -> None:
    msg = camera_info_to_msg(model, stamp_ns, 'pocket/camera_optical')
    assert msg.header.frame_id == 'pocket/camera_optical'
    assert from_time_msg(msg.header.stamp) == stamp_ns
    assert camera_of(msg) == model


@pytest.mark.parametrize(('model', 'n', 'name'), [
    ('fisheye', 4, 'equidistant'), ('pinhole', 5, 'plumb_bob'), ('pinhole', 0, 'plumb_bob'),
    ('pinhole', 8, 'rational_polynomial'),
])
def test_distortion_model_names(model: str, n: int, name: str) -> None:
    camera = CameraModel(model, 640, 480, 300.0, 310.0, 320.0, 240.0,  # type: ignore[arg-type]
                         tuple(0.01 * i for i in range(n)))
    msg = camera_info_to_msg(camera, 0, 'c')
    assert msg.distortion_model == name
    assert list(msg.d) == list(camera.distortion)


def test_k_p_and_r_are_filled() -> None:
    camera = CameraModel('fisheye', 640, 480, 300.0, 310.0, 320.5, 240.5, (0.1, 0.0, 0.0, 0.0))
    msg = camera_info_to_msg(camera, 0, 'c')
    assert (msg.width, msg.height) == (640, 480)
    np.testing.assert_array_equal(msg.k, [300.0, 0, 320.5, 0, 310.0, 240.5, 0, 0, 1])
    np.testing.assert_array_equal(msg.p, [300.0, 0, 320.5, 0, 0, 310.0, 240.5, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(msg.r, np.eye(3).ravel())


def test_unknown_distortion_model_rejected() -> None:
    msg = camera_info_to_msg(CameraModel('pinhole', 4, 4, 1.0, 1.0, 2.0, 2.0), 0, 'c')
    msg.distortion_model = 'kannala_brandt'
    with pytest.raises(WireError, match="'kannala_brandt' is not one of"):
        camera_of(msg)


def test_skewed_k_rejected() -> None:
    msg = camera_info_to_msg(CameraModel('pinhole', 4, 4, 1.0, 1.0, 2.0, 2.0), 0, 'c')
    msg.k[1] = 0.5
    with pytest.raises(WireError, match='K must be'):
        camera_of(msg)


def test_camera_info_with_wrong_distortion_count_rejected() -> None:
    msg = camera_info_to_msg(CameraModel('fisheye', 4, 4, 1.0, 1.0, 2.0, 2.0,
                                         (0.0, 0.0, 0.0, 0.0)), 0, 'c')
    msg.d = [0.0] * 5
    with pytest.raises(WireError, match='fisheye distortion needs'):
        camera_of(msg)


def test_uncalibrated_camera_info_rejected() -> None:
    with pytest.raises(WireError, match='uncalibrated'):
        camera_of(CameraInfo())
