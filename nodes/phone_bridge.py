"""phone_bridge: protocol v1 WebSocket server for the phones, publishing their topics.

Wiring only: :class:`robopocket_ros.bridge.PhoneBridgeServer` runs the sessions in its own
asyncio thread and hands checked frames to this node, which publishes them (rclpy publish
is thread-safe); what other nodes publish for a device goes back to its phone.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from sensor_msgs.msg import CameraInfo, CompressedImage, JointState
from std_msgs.msg import Header, String

from robopocket_ros.bridge import BridgeSettings, PhoneBridgeServer, SessionInfo, WorldFrame
from robopocket_ros.bridge.errors import RelayError
from robopocket_ros.bridge.relay import (
    FeedbackThrottle,
    ForesightPairer,
    FrameIndex,
    episode_ack_message,
    feedback_message,
    foresight_message,
    replay_message,
)
from robopocket_ros.dashboard import FleetBoard
from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.trajectory import ForesightMeta, ForesightPath
from robopocket_ros.geometry import matrix_from_pose7, optical_in_tcp
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.msg_adapters.camera import camera_info_to_msg
from robopocket_ros.msg_adapters.diagnostics import tracking_to_status
from robopocket_ros.msg_adapters.events import event_to_msg
from robopocket_ros.msg_adapters.extras import extras_to_msg
from robopocket_ros.msg_adapters.gripper import gripper_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg
from robopocket_ros.msg_adapters.pose import pose7_to_msg, pose_stamped_to_msg
from robopocket_ros.msg_adapters.time import to_time_msg
from robopocket_ros.msg_adapters.trajectory import foresight_meta_from_msg, foresight_path_from_msg
from robopocket_ros.msg_adapters.transform import pose_to_transform_msg, transform_stamped_to_msg
from robopocket_ros.nodes.kit.fleet import FleetFeed
from robopocket_ros.nodes.kit.live_tf import live_tf
from robopocket_ros.nodes.kit.parameters import declare_config
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_PUB
from robopocket_ros.nodes.kit.runner import run_node
from robopocket_ros.protocol import Foresight, Model, Pose7
from robopocket_ros.wire import topics
from robopocket_ros.wire.decode import verdicts_of
from robopocket_ros.wire.errors import WireError
from robopocket_ros.wire.session import SessionMeta

NODE_NAME = 'phone_bridge'


@dataclass
class PhoneBridgeConfig:
    """Parameters of the phone bridge (defaults also in config/phone_bridge.yaml)."""

    bridge: BridgeSettings = field(default_factory=lambda: BridgeSettings(host='0.0.0.0'))


INFERENCE_WATCH_S = 1.0
"""How often the bridge looks whether an inference node still publishes /model/version."""
LIVE = frozenset({'bridge.feedback_rate_hz'})
"""Parameters applied while running (the feedback rate: from every phone's next verdict)."""


class _Device:
    """The publishers and relay subscriptions of one device name (kept across its sessions
    until it has been idle for ``bridge.idle_device_s``)."""

    def __init__(self, node: PhoneBridgeNode, device: str, feedback_rate_hz: float) -> None:
        def pub(msg_type: Any, name: str, qos: Any) -> Publisher:
            return node.create_publisher(msg_type, topics.device_topic(device, name), qos)

        self.device = device
        self.image = pub(CompressedImage, topics.IMAGE, STREAM_PUB)
        self.camera_info = pub(CameraInfo, topics.CAMERA_INFO, LATCHED)
        self.extrinsic = pub(TransformStamped, topics.CAMERA_EXTRINSIC, LATCHED)
        self.tcp_in_camera: Pose7 | None = None
        """The hello's ``tcp_in_camera`` last published on ``camera/tcp_to_camera``."""
        self.tcp_pose = pub(PoseStamped, topics.TCP_POSE, STREAM_PUB)
        self.gripper = pub(JointState, topics.GRIPPER, STREAM_PUB)
        self.tracking = pub(DiagnosticStatus, topics.TRACKING, STREAM_PUB)
        self.intervene = pub(Header, topics.INTERVENE, EVENTS)
        self.episode = pub(String, topics.EPISODE, EVENTS)
        self.robot_base = pub(PoseStamped, topics.ROBOT_BASE, LATCHED)
        self.session = pub(String, topics.SESSION, LATCHED)
        self.extras: dict[str, Publisher] = {}
        self._node = node
        self.optical_frame = topics.optical_frame(device)
        self.tcp_frame = topics.tcp_frame(device)
        self.throttle = FeedbackThrottle(feedback_rate_hz)
        self.pairer = ForesightPairer()
        self._dropped_logged = 0
        self.frames = FrameIndex()
        self.acks = node.create_subscription(
            String, topics.device_topic(device, topics.EPISODE_ACK), self._on_ack, EVENTS)
        self.relays: list[Subscription] = [
            node.create_subscription(Path, topics.device_topic(device, topics.FORESIGHT_PATH),
                                     self._on_path, EVENTS),
            node.create_subscription(String, topics.device_topic(device, topics.FORESIGHT_META),
                                     self._on_meta, EVENTS),
            node.create_subscription(DiagnosticArray,
                                     topics.device_topic(device, topics.VALIDITY),
                                     self._on_validity, EVENTS),
            self.acks,
            node.create_subscription(String, topics.device_topic(device, topics.REPLAY),
                                     self._on_replay, EVENTS),
        ]

    def add_extras(self, names: frozenset[str]) -> None:
        """Publishers for extras names not published yet."""
        for name in names - self.extras.keys():
            self.extras[name] = self._node.create_publisher(
                JointState, topics.extras_topic(self.device, name), STREAM_PUB)

    def destroy(self) -> None:
        """Destroy every publisher and subscription of the device."""
        node = self._node
        for pub in (self.image, self.camera_info, self.extrinsic, self.tcp_pose, self.gripper,
                    self.tracking, self.intervene, self.episode, self.robot_base,
                    self.session, *self.extras.values()):
            node.destroy_publisher(pub)
        for sub in self.relays:
            node.destroy_subscription(sub)

    # ---- relays (executor thread) ------------------------------------------------------

    def _relay(self, what: str, build: Any) -> None:
        try:
            message = build()
        except (RobopocketError, ValueError) as exc:     # ours, or an ack that is not JSON
            self._node.get_logger().warning(f'{self.device}: {what} not relayed: {exc}')
            return
        if message is not None:
            self._node.server.send(self.device, message)

    def _on_path(self, msg: Path) -> None:
        self._relay('foresight path', lambda: self._foresight(
            self.pairer.add_path(foresight_path_from_msg(msg))))

    def _on_meta(self, msg: String) -> None:
        self._relay('foresight meta', lambda: self._foresight(
            self.pairer.add_meta(foresight_meta_from_msg(msg))))

    def _foresight(self, pair: tuple[ForesightPath, ForesightMeta] | None) -> Foresight | None:
        """The phone's foresight once both halves of a key are here; warns (throttled) of
        halves the pairer dropped unmatched."""
        if self.pairer.dropped != self._dropped_logged:
            self._dropped_logged = self.pairer.dropped
            self._node.get_logger().warning(
                f'{self.device}: {self.pairer.dropped} foresight halves dropped unmatched so '
                f'far, the last {self.pairer.last_dropped}', throttle_duration_sec=10.0)
        if pair is None:
            return None
        path, meta = pair
        message = foresight_message(path, meta, self.frames.seq_of(path.stamp_ns))
        self._node.board.on_foresight(self.device, meta, time.time_ns())
        return message

    def _on_validity(self, msg: DiagnosticArray) -> None:
        try:
            verdicts = verdicts_of(msg)
        except WireError as exc:
            self._node.get_logger().warning(f'{self.device}: validity not relayed: {exc}')
            return
        now = time.time_ns()
        for verdict in verdicts:
            if verdict.device != self.device:
                continue
            self._node.board.on_verdict(self.device, verdict.valid, verdict.reasons, now)
            try:
                seq = self.frames.seq_of(verdict.stamp_ns)
            except RelayError as exc:
                self._node.get_logger().warning(f'{self.device}: feedback not relayed: {exc}')
                continue
            if self.throttle.admit(verdict.valid, now):
                self._node.server.send(self.device, feedback_message(verdict, seq))

    def _on_ack(self, msg: String) -> None:
        def build() -> Any:
            payload = json.loads(msg.data)
            message = episode_ack_message(payload)
            self._node.board.on_ack(self.device, payload, time.time_ns())
            return message
        self._relay('episode_ack', build)

    def _on_replay(self, msg: String) -> None:
        self._relay('replay', lambda: replay_message(json.loads(msg.data)))


class PhoneBridgeNode(Node):
    """Serves phones over WebSocket and publishes their topics under /<device>/."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self.config = declare_config(self, PhoneBridgeConfig, live=LIVE,
                                     apply=self._reconfigure)
        self._devices: dict[str, _Device] = {}
        self._devices_lock = threading.Lock()
        self.board = FleetBoard()
        """What the fleet dashboard shows (docs/dashboard.md)."""
        self.server = PhoneBridgeServer(self.config.bridge, self,
                                        dashboard=self.board.snapshot_json)
        FleetFeed(self, self.board, self.server.sessions)
        self.live_tf = live_tf(self)
        """``/tf`` and ``/tf_static`` where tf2_msgs imports, else None."""
        if not self.config.bridge.token:
            self.get_logger().warning('no token configured: pairing token for this run is '
                                      f'{self.server.token}')
        self.create_subscription(String, topics.MODEL_VERSION, self._on_model_version, LATCHED)
        self.create_subscription(String, topics.DATASET_STATUS, self._on_dataset_status,
                                 LATCHED)
        self.create_timer(INFERENCE_WATCH_S, self._watch_inference)
        self.server.start()
        self.get_logger().info(f'serving phones at {self.server.url}')
        if self.server.page_url is not None:
            self.get_logger().info(f'web phone at {self.server.page_url} (`robopocket pair` '
                                   'prints the link with the token, and its QR code)')

    def _reconfigure(self, config: PhoneBridgeConfig) -> None:
        """Apply the LIVE parameters."""
        with self._devices_lock:
            self.config = config
            for dev in self._devices.values():
                dev.throttle = FeedbackThrottle(config.bridge.feedback_rate_hz)

    def destroy_node(self) -> None:
        """Close every phone session, then the node."""
        self.server.stop()
        super().destroy_node()

    def _device(self, device: str) -> _Device:
        with self._devices_lock:
            dev = self._devices.get(device)
            if dev is None:
                dev = _Device(self, device, self.config.bridge.feedback_rate_hz)
                self._devices[device] = dev
            return dev

    def _watch_inference(self) -> None:
        """Tell the phones (``model`` null) when no inference node publishes
        ``/model/version`` any more: stopped, crashed, or its host unreachable (noticed
        when DDS drops the participant, within its lease). Its return re-latches the
        version."""
        if self.server.model_version is not None and not self.count_publishers(
                topics.MODEL_VERSION):
            self.get_logger().warning(
                f'no inference node publishes {topics.MODEL_VERSION} any more: the phones '
                'are told there is no model (no foresight until one is back)')
            self._set_model(None)

    def _set_model(self, version: str | None) -> None:
        self.board.on_model(version, time.time_ns())
        if version != self.server.model_version:
            self.server.model_version = version
            self.server.broadcast(Model(version=version))

    def _on_dataset_status(self, msg: String) -> None:
        """The writer's room for new devices (a status without it: unknown)."""
        try:
            room = json.loads(msg.data).get('recording', {}).get('devices_room')
        except (ValueError, AttributeError):
            room = None
        self.server.set_recording_room(room if isinstance(room, int) else None)

    def _on_model_version(self, msg: String) -> None:
        try:
            version = json.loads(msg.data).get('version')
        except (ValueError, AttributeError) as exc:
            self.get_logger().warning(f'/model/version is not JSON {{"version": ...}}: {exc}')
            return
        if version is not None and not isinstance(version, str):
            self.get_logger().warning(f'/model/version version must be a string or null, '
                                      f'got {version!r}')
            return
        self._set_model(version)

    # ---- BridgeSink: entities (the server's worker thread) -------------------------------

    def session_started(self, info: SessionInfo) -> None:
        """Publishers for the device; latch its session (rig, arm, user) and CameraInfo, and
        its camera extrinsic when the hello gives a new one."""
        dev = self._device(info.device)
        dev.session.publish(String(data=SessionMeta(info.device, info.rig, info.arm,
                                                    info.user).to_json()))
        dev.camera_info.publish(camera_info_to_msg(info.camera, info.connected_ns,
                                                   dev.optical_frame))
        if info.tcp_in_camera != dev.tcp_in_camera:
            dev.tcp_in_camera = info.tcp_in_camera
            extrinsic = transform_stamped_to_msg(
                optical_in_tcp(matrix_from_pose7(info.tcp_in_camera)), info.connected_ns,
                dev.tcp_frame, dev.optical_frame)
            dev.extrinsic.publish(extrinsic)
            if self.live_tf is not None:
                self.live_tf.static(extrinsic)

    def add_extras(self, info: SessionInfo, names: frozenset[str]) -> None:
        """Publishers for the device's new extras names."""
        self._devices[info.device].add_extras(names)

    def device_idle(self, device: str) -> None:
        """Destroy the publishers and subscriptions of a device idle for idle_device_s."""
        with self._devices_lock:
            dev = self._devices.pop(device, None)
        if dev is not None:
            dev.destroy()
            self.get_logger().info(f'{device}: idle for {self.config.bridge.idle_device_s:g} '
                                   's: its topics are destroyed')

    # ---- BridgeSink: input (the server's loop thread) ----------------------------------

    def frame(self, info: SessionInfo, frame: WorldFrame) -> None:
        """Publish one frame: every part stamped alike (extras, tracking, image, gripper,
        then the TCP pose), so consumers join them by stamp (robopocket_ros.wire.join)."""
        dev = self._devices[info.device]
        stamp = frame.stamp_ns
        dev.frames.add(stamp, frame.seq)
        for name, values in frame.extras.items():
            dev.extras[name].publish(extras_to_msg(values, stamp, name))
        dev.tracking.publish(tracking_to_status(info.device, frame.tracking, frame.features,
                                                stamp))
        if frame.image is not None:
            dev.image.publish(compressed_to_msg(frame.image, stamp, dev.optical_frame))
        dev.gripper.publish(gripper_to_msg(frame.gripper_width, stamp))
        tcp = PoseStamped(header=Header(stamp=to_time_msg(stamp), frame_id=topics.WORLD_FRAME),
                          pose=pose7_to_msg(frame.tcp_pose))
        dev.tcp_pose.publish(tcp)
        if self.live_tf is not None:
            self.live_tf.pose(tcp, dev.tcp_frame)

    def episode(self, info: SessionInfo, event: EpisodeEvent) -> None:
        """Publish an episode event."""
        self._devices[info.device].episode.publish(event_to_msg(event))
        self.board.on_episode_event(event)

    def episode_writers(self, info: SessionInfo) -> int:
        """The dataset writers there for the device: publishers matched to its episode_ack
        subscription (a writer makes one for each device it records)."""
        device = self._devices.get(info.device)
        return 0 if device is None else device.acks.get_publisher_count()

    def intervene(self, info: SessionInfo, stamp_ns: int) -> None:
        """Publish the button press."""
        self._devices[info.device].intervene.publish(
            Header(stamp=to_time_msg(stamp_ns), frame_id=info.device))

    def robot_base(self, info: SessionInfo, pose_world: FloatArray, stamp_ns: int) -> None:
        """Latch the robot base pose."""
        msg = pose_stamped_to_msg(pose_world, stamp_ns, topics.WORLD_FRAME)
        self._devices[info.device].robot_base.publish(msg)
        if self.live_tf is not None:
            self.live_tf.static(pose_to_transform_msg(msg, topics.robot_base_frame(info.device)))

    def session_ended(self, info: SessionInfo, reason: str) -> None:
        """Log it (publishers stay until the device is idle: latched CameraInfo and
        robot_base outlive a session)."""
        self.get_logger().info(f'{info.device}: session {info.session} ended ({reason})')


def main(args: list[str] | None = None) -> None:
    """Run the phone bridge until Ctrl-C."""
    run_node(PhoneBridgeNode, args)


if __name__ == '__main__':
    main()
