"""Every adapter family through real DDS on loopback: publish, receive, convert back.

Each case publishes with the QoS its topic uses (nodes/kit/qos.py) and subscribes the way a
consumer does, in a fresh Context and domain, then checks the decoded value exactly.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import pytest
from conftest import spin_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, JointState
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.domain.trajectory import ForesightMeta, Trajectory
from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.msg_adapters.camera import camera_info_to_msg
from robopocket_ros.msg_adapters.diagnostics import tracking_to_status, verdicts_to_array
from robopocket_ros.msg_adapters.events import (
    event_from_msg,
    event_to_msg,
    json_from_msg,
    json_to_msg,
)
from robopocket_ros.msg_adapters.extras import extras_to_msg
from robopocket_ros.msg_adapters.gripper import gripper_to_msg, joints_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg, image_from_msg, image_to_msg
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.msg_adapters.trajectory import (
    foresight_meta_from_msg,
    foresight_meta_to_msg,
    trajectory_from_path,
    trajectory_to_markers,
    trajectory_to_path,
)
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_PUB, STREAM_SUB
from robopocket_ros.wire.decode import (
    camera_of,
    extras_of,
    gripper_of,
    joints_of,
    jpeg_of,
    pose_of,
    tracking_of,
    verdicts_of,
)

STAMP = 1_765_000_000_123_456_789
RGB = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
DEPTH = np.random.default_rng(1).integers(0, 2**16, (48, 64), dtype=np.uint16)
JPEG = encode_jpeg(RGB)
POSE = matrix_from_pose7([0.4, -0.1, 0.3, 0.1, 0.2, 0.3, 0.9])
TRAJ = Trajectory(poses=np.stack([POSE] * 4), widths=np.array([0.0, 0.02, 0.04, 0.085]),
                  dt=0.1, start_stamp_ns=STAMP)
CAMERA = CameraModel('fisheye', 640, 480, 285.1, 285.3, 320.2, 239.7, (0.1, -0.02, 0.003, 0.0))
VERDICTS = [Verdict('pocket', 7, STAMP, False, Level.ERROR, ('unreachable',), {'kappa': 31.5},
                    (0.1, -0.7, 0.0, 1.5, 0.0, 0.7, 0.0)),
            Verdict('pocket', 8, STAMP + 1, True, Level.OK)]
EVENT = EpisodeEvent('start', 'e-1', 'pocket', STAMP, 'correction', task='sort blocks')
META = ForesightMeta(3, STAMP, 'v2', [0.0, 0.085], 0.1, 8, 61.5)


class Case(NamedTuple):
    """One message family: its type, a message to send and a check of what arrives."""

    msg_type: Any
    build: Callable[[], Any]
    check: Callable[[Any], None]
    pub_qos: QoSProfile = STREAM_PUB
    sub_qos: QoSProfile = STREAM_SUB


def _check_image(msg: Image) -> None:
    np.testing.assert_array_equal(image_from_msg(msg), RGB)
    assert (msg.header.frame_id, msg.header.stamp.nanosec) == ('pocket/camera_optical',
                                                               123_456_789)


def _check_path(msg: Path) -> None:
    back = trajectory_from_path(msg, TRAJ.widths)
    np.testing.assert_allclose(back.poses, TRAJ.poses, atol=1e-12)
    assert (back.start_stamp_ns, back.dt) == (STAMP, pytest.approx(0.1, abs=1e-12))


def _check_markers(msg: MarkerArray) -> None:
    assert [m.type for m in msg.markers[1:]] == [Marker.SPHERE] * 4 + [Marker.LINE_STRIP]
    assert msg.markers[0].action == Marker.DELETEALL


CASES: dict[str, Case] = {
    'image_rgb8': Case(Image, lambda: image_to_msg(RGB, 'rgb8', STAMP, 'pocket/camera_optical'),
                       _check_image),
    'image_16uc1': Case(Image, lambda: image_to_msg(DEPTH, '16UC1', STAMP),
                        lambda m: np.testing.assert_array_equal(image_from_msg(m), DEPTH)),
    'compressed_image': Case(CompressedImage, lambda: compressed_to_msg(JPEG, STAMP),
                             lambda m: _assert_equal(jpeg_of(m)[0], JPEG)),
    'pose_stamped': Case(PoseStamped, lambda: pose_stamped_to_msg(POSE, STAMP, 'world'),
                         lambda m: _assert_pose(pose_of(m))),
    'gripper': Case(JointState, lambda: gripper_to_msg(0.0425, STAMP),
                    lambda m: _assert_equal(gripper_of(m), (0.0425, STAMP))),
    'joints': Case(JointState, lambda: joints_to_msg(['j1', 'j2'], [0.5, -1.25], STAMP),
                   lambda m: _assert_joints(joints_of(m))),
    'foresight_path': Case(Path, lambda: trajectory_to_path(TRAJ), _check_path, EVENTS, EVENTS),
    'foresight_meta': Case(String, lambda: foresight_meta_to_msg(META),
                           lambda m: _assert_equal(foresight_meta_from_msg(m), META),
                           EVENTS, EVENTS),
    'foresight_markers': Case(MarkerArray, lambda: trajectory_to_markers(TRAJ, 'f', STAMP),
                              _check_markers, EVENTS, EVENTS),
    'camera_info': Case(CameraInfo, lambda: camera_info_to_msg(CAMERA, STAMP, 'pocket/cam'),
                        lambda m: _assert_equal(camera_of(m), CAMERA),
                        LATCHED, LATCHED),
    'validity': Case(DiagnosticArray, lambda: verdicts_to_array(VERDICTS, STAMP),
                     lambda m: _assert_equal(verdicts_of(m), VERDICTS), EVENTS, EVENTS),
    'tracking': Case(DiagnosticStatus, lambda: tracking_to_status('pocket', 'normal', 312, 9),
                     lambda m: _assert_equal(tracking_of(m), ('normal', 312, 9))),
    'extras': Case(JointState, lambda: extras_to_msg([1.5, -2.25, 3.0], STAMP, 'force'),
                   lambda m: _assert_extras(extras_of(m))),
    'episode_event': Case(String, lambda: event_to_msg(EVENT),
                          lambda m: _assert_equal(event_from_msg(m), EVENT), EVENTS, EVENTS),
    'json': Case(String, lambda: json_to_msg({'episode': 'e-1', 'status': 'saved'}),
                 lambda m: _assert_equal(json_from_msg(m), {'episode': 'e-1',
                                                            'status': 'saved'}),
                 EVENTS, EVENTS),
}


def _assert_equal(actual: object, expected: object) -> None:
    assert actual == expected


def _assert_extras(got: tuple[np.ndarray, int]) -> None:
    values, stamp = got
    assert stamp == STAMP
    assert values.dtype == np.float32
    np.testing.assert_array_equal(values, [1.5, -2.25, 3.0])


def _assert_pose(decoded: tuple[np.ndarray, int, str]) -> None:
    pose, stamp, frame = decoded
    np.testing.assert_allclose(pose, POSE, atol=1e-12)
    assert (stamp, frame) == (STAMP, 'world')


def _assert_joints(decoded: tuple[list[str], np.ndarray, int]) -> None:
    names, positions, stamp = decoded
    assert names == ['j1', 'j2'] and stamp == STAMP
    np.testing.assert_array_equal(positions, [0.5, -1.25])


@pytest.mark.parametrize('name', sorted(CASES))
def test_adapter_round_trips_through_dds(
    name: str, ros_context: Context, executor: SingleThreadedExecutor
) -> None:
    case = CASES[name]
    node = Node(f'adapter_{name}', context=ros_context)
    executor.add_node(node)
    received: list[Any] = []
    topic = f'/adapters/{name}'
    node.create_subscription(case.msg_type, topic, received.append, case.sub_qos)
    publisher = node.create_publisher(case.msg_type, topic, case.pub_qos)
    spin_until(executor, lambda: publisher.get_subscription_count() > 0, what='DDS match')
    msg, sent_at = case.build(), [-1.0]

    def arrived() -> bool:
        # Best-effort readers may still be matching the writer: resend every 0.5 s.
        if not received and time.monotonic() - sent_at[0] > 0.5:
            publisher.publish(msg)
            sent_at[0] = time.monotonic()
        return bool(received)

    spin_until(executor, arrived, timeout=10.0, what=f'{name} message')
    case.check(received[0])
    node.destroy_node()
