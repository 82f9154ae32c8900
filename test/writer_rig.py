"""Test rig for the dataset writer: the node, a stand-in bridge, a stand-in rig aligner."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, CompressedImage, JointState
from std_msgs.msg import String

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import EpisodeAction, EpisodeEvent
from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.msg_adapters.camera import camera_info_to_msg
from robopocket_ros.msg_adapters.diagnostics import tracking_to_status, verdicts_to_array
from robopocket_ros.msg_adapters.events import event_to_msg
from robopocket_ros.msg_adapters.extras import extras_to_msg
from robopocket_ros.msg_adapters.gripper import gripper_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.msg_adapters.transform import transform_stamped_to_msg
from robopocket_ros.nodes.dataset_writer import DatasetWriterNode
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_PUB
from robopocket_ros.rig import WorldAlignment
from robopocket_ros.wire import topics

CAMERA = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0, (0.1, 0.01, 0.0, 0.0))
JPEG = b'\xff\xd8\xff\xe0' + bytes(range(256)) * 4 + b'\xff\xd9'


def writer_node(context: Context, data_root: Path, **overrides: Any) -> DatasetWriterNode:
    """A dataset writer on ``data_root`` with quick discovery."""
    params = {'data_root': str(data_root), 'discovery_period_s': 0.1, **overrides}
    return DatasetWriterNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])


class FakeBridge:
    """Publishes one device's topics as the phone bridge does (same types and QoS)."""

    def __init__(self, context: Context, device: str = 'pocket_left',
                 extras: tuple[str, ...] = ('force',)) -> None:
        self.node = Node('fake_bridge', context=context)
        self.device = device
        n, t = self.node, lambda name: topics.device_topic(device, name)
        self.image = n.create_publisher(CompressedImage, t(topics.IMAGE), STREAM_PUB)
        self.camera_info = n.create_publisher(CameraInfo, t(topics.CAMERA_INFO), LATCHED)
        self.tcp_pose = n.create_publisher(PoseStamped, t(topics.TCP_POSE), STREAM_PUB)
        self.gripper = n.create_publisher(JointState, t(topics.GRIPPER), STREAM_PUB)
        self.tracking = n.create_publisher(DiagnosticStatus, t(topics.TRACKING), STREAM_PUB)
        self.episode = n.create_publisher(String, t(topics.EPISODE), EVENTS)
        self.robot_base = n.create_publisher(PoseStamped, t(topics.ROBOT_BASE), LATCHED)
        self.validity = n.create_publisher(DiagnosticArray, t(topics.VALIDITY), EVENTS)
        self.extras = {name: n.create_publisher(JointState,
                                                topics.extras_topic(device, name), STREAM_PUB)
                       for name in extras}
        self.acks: list[dict[str, Any]] = []
        self.replays: list[dict[str, Any]] = []
        self.announced: list[dict[str, Any]] = []
        n.create_subscription(String, t(topics.EPISODE_ACK),
                              lambda m: self.acks.append(json.loads(m.data)), EVENTS)
        n.create_subscription(String, t(topics.REPLAY),
                              lambda m: self.replays.append(json.loads(m.data)), EVENTS)
        n.create_subscription(String, topics.DATASET_EPISODES,
                              lambda m: self.announced.append(json.loads(m.data)), EVENTS)
        self.seq = 0

    def streams(self) -> list[Any]:
        """Every publisher the writer must subscribe to."""
        return [self.image, self.camera_info, self.tcp_pose, self.gripper, self.tracking,
                self.episode, self.robot_base, self.validity, *self.extras.values()]

    def writer_matched(self) -> bool:
        """Whether the writer subscribes to every stream (and we hear its acks)."""
        return (all(p.get_subscription_count() > 0 for p in self.streams())
                and self.node.count_publishers(
                    topics.device_topic(self.device, topics.EPISODE_ACK)) > 0)

    def latched(self, stamp_ns: int) -> None:
        """Camera info and robot base, as a phone's hello and placement give them."""
        self.camera_info.publish(camera_info_to_msg(CAMERA, stamp_ns,
                                                    f'{self.device}/camera_optical'))
        self.robot_base.publish(pose_stamped_to_msg(
            matrix_from_pose7([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]), stamp_ns, 'world'))

    def event(self, action: EpisodeAction, episode: str, stamp_ns: int, **kw: Any) -> None:
        """An episode event."""
        self.episode.publish(event_to_msg(EpisodeEvent(
            action=action, episode=episode, device=self.device, stamp_ns=stamp_ns, **kw)))

    def frame(self, stamp_ns: int, x: float, width: float) -> None:
        """One phone frame: image, pose, gripper, tracking, extras (the bridge's order)."""
        self.seq += 1
        self.image.publish(compressed_to_msg(JPEG, stamp_ns, f'{self.device}/camera_optical'))
        pose = matrix_from_pose7([x, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])
        self.tcp_pose.publish(pose_stamped_to_msg(pose, stamp_ns, 'world'))
        self.gripper.publish(gripper_to_msg(width, stamp_ns))
        self.tracking.publish(tracking_to_status(self.device, 'normal', 120, stamp_ns))
        for name, pub in self.extras.items():
            pub.publish(extras_to_msg(np.array([x, width], dtype=np.float32), stamp_ns, name))

    def verdicts(self, items: list[tuple[int, int, bool]], stamp_ns: int) -> None:
        """Validator verdicts ``(seq, stamp, valid)``."""
        self.validity.publish(verdicts_to_array(
            [Verdict(self.device, seq, stamp, valid, Level.OK if valid else Level.ERROR,
                     () if valid else ('unreachable',)) for seq, stamp, valid in items],
            stamp_ns))


class AlignmentPublisher:
    """Publishes a rig's world alignment as the rig aligner does (both topics, latched)."""

    def __init__(self, context: Context, rig: str, left: str, right: str) -> None:
        self.node = Node('test_rig_aligner', context=context)
        self.rig, self.left, self.right = rig, left, right
        self.transform = self.node.create_publisher(
            TransformStamped, topics.rig_topic(rig, topics.RIG_RIGHT_IN_LEFT), LATCHED)
        self.json = self.node.create_publisher(
            String, topics.rig_topic(rig, topics.RIG_ALIGNMENT), LATCHED)

    def publish(self, right_world_in_left: npt.NDArray[np.float64], stamp_ns: int) -> None:
        alignment = WorldAlignment(self.rig, self.left, self.right, right_world_in_left, 0.001,
                                   0.1, {'left': 10, 'right': 10}, stamp_ns)
        self.json.publish(String(data=alignment.to_json()))
        self.transform.publish(transform_stamped_to_msg(
            right_world_in_left, stamp_ns, topics.device_world_frame(self.left),
            topics.device_world_frame(self.right)))

    def heard(self) -> bool:
        """Whether the writer subscribes to both topics."""
        return all(p.get_subscription_count() > 0 for p in (self.transform, self.json))
