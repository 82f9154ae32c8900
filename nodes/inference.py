"""Inference node: remote inference with visual foresight for every phone (docs/policy.md).

A timer discovers devices (``/<device>/tcp_pose`` topics) and opens one session per device
(frames, robot base, episode state, current plan). Callbacks only convert messages, update
the session and hand queries to :class:`robopocket_ros.inference.InferenceServer`, whose
single worker thread runs the model (queries of several devices in one batch) and calls
back here to publish ``foresight/path``, ``foresight/meta``, ``foresight/markers`` (and
``camera/foresight_overlay`` when enabled). With ``samples`` > 1 each query draws that many
plans in the same pass: the medoid is the foresight, the meta carries every plan and the
spread, ``foresight/uncertainty`` the spread alone, and the markers grow with it. New
weights arrive on ``/model/checkpoint``, are validated on the server's loader thread (also:
a live device must send what the model observes, and a probe prediction must be finite)
and swapped in between queries; every swap or rejection is published on the latched
``/model/version``. At each batch's start and end ``/inference/busy`` says how many queries
run or wait, so the trainer yields to them.

Under a bimanual model (its spec has ``arms``) the node serves rigs: each device's latched
``/<device>/session`` says its rig and arm; a rig's queries fire on its left arm's schedule
(or an intervene on either phone), pair the left frame with the right arm's nearest
(:class:`robopocket_ros.inference.rig.RigPairing`), map the right arm into the left arm's
world by ``/rig/<rig>/right_world_in_left`` when one is heard, and publish one foresight
per arm, each in its phone's world, with the same query id and model version.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import torch
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from sensor_msgs.msg import CameraInfo, CompressedImage
from std_msgs.msg import Header, String, UInt8MultiArray
from visualization_msgs.msg import MarkerArray

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.domain.events import Arm
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.foresight import camera_optical_pose, render_overlay
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.inference import (
    ArmForesight,
    ArmInput,
    DeviceSession,
    InferenceServer,
    ModelEvent,
    Pairing,
    Plan,
    QueryRequest,
    QueryResult,
    QueryRules,
    RigInput,
    RigPairing,
)
from robopocket_ros.inference.answer import foresight_meta, uncertainty_report
from robopocket_ros.inference.session import Trigger
from robopocket_ros.msg_adapters.events import event_from_msg, json_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg
from robopocket_ros.msg_adapters.model import checkpoint_from_msg
from robopocket_ros.msg_adapters.trajectory import (
    foresight_meta_to_msg,
    trajectory_to_markers,
    trajectory_to_path,
)
from robopocket_ros.msg_adapters.transform import transform_stamped_from_msg
from robopocket_ros.nodes.kit.graph import watch_devices
from robopocket_ros.nodes.kit.intake import FrameIntake
from robopocket_ros.nodes.kit.parameters import declare_config
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_PUB
from robopocket_ros.nodes.kit.runner import run_node
from robopocket_ros.policy import PolicyConfig, resolve_backend, resolve_device
from robopocket_ros.policy.host import PolicyHost
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire import topics
from robopocket_ros.wire.decode import camera_of, pose_of
from robopocket_ros.wire.errors import WireError
from robopocket_ros.wire.join import FrameJoin
from robopocket_ros.wire.session import SessionMeta

NODE_NAME = 'inference'
SAMPLES_DEFAULT = 2
"""The largest K whose query took at most 1.3 × one plan's (bench/model_speed.py
--samples, docs/benchmarks.md "Model speed")."""


@dataclass
class InferenceConfig:
    """Parameters of the inference node (defaults also in config/inference.yaml)."""

    checkpoint: str = setting('', "checkpoint file served at start-up; '' waits for the "
                              'trainer on /model/checkpoint')
    device: str = setting('auto', 'torch device: auto (CUDA if available), cpu or cuda')
    backend: str = setting('auto', 'model backend: auto (openvino on the CPU, eager on CUDA), '
                           'eager (torch, the reference) or openvino (CPU only)')
    max_batch: int = setting(8, 'most queries in one forward pass', range=(1, 64))
    discovery_period_s: float = setting(0.5, 'seconds between looks for new devices',
                                        range=(0.05, 10.0))
    devices: list[str] = setting([], 'serve only these devices ([] = every device that '
                                 'appears)')
    publish_overlay: bool = setting(False, 'publish camera/foresight_overlay (the image with '
                                    'the foresight drawn in, for RViz / Foxglove)')
    tcp_in_camera: list[float] = setting(
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        'overlay only: the TCP pose in the ARKit camera frame [x, y, z, qx, qy, qz, qw], as '
        "the phone's hello tcp_in_camera")
    torch_threads: int = setting(1, 'torch intra-op threads (0 = torch default); 1 because '
                                 'on a CPU shared with other nodes more threads were slower',
                                 range=(0, 256))
    samples: int = setting(SAMPLES_DEFAULT, 'plans sampled per query in one batched pass '
                           '(1: one plan, no spread); the medoid is shown and the spread '
                           'published', range=(1, 64))
    seed: int = setting(0, 'seed of the sampling noise: with the same seed, query n of a '
                        'device draws the same noise in every run', range=(0, 2**31 - 1))
    model_process: bool = setting(True, 'run the model in a child process of its own, so the '
                                  "node's ROS callbacks never hold a query up (false: in a "
                                  'thread of the node)')
    rules: QueryRules = field(default_factory=QueryRules)


LIVE = frozenset({'rules', 'tcp_in_camera'})
"""Parameters applied while running: the query rules (every device's next frame) and the
overlay's camera offset (the next overlay)."""
UNSERVED_LOG_PERIOD_S = 5.0
"""The same reason a device's trigger made no query is logged at most this often."""


class _Device:
    """ROS wiring of one device: its subscriptions and publishers around a DeviceSession."""

    def __init__(self, node: InferenceNode, device: str) -> None:
        self.device = device
        self.session = DeviceSession(device, node.rules, FrameJoin(
            'exact', need_image=node.need_image, need_extras=node.need_extras))
        self.camera: CameraModel | None = None
        self._node = node
        self.intake = FrameIntake(node, device, self.session.join, self._frame,
                                  ('tcp_pose', 'gripper', 'image'), lock=node.lock)
        t = topics.device_topic
        self.path_pub: Publisher = node.create_publisher(
            Path, t(device, topics.FORESIGHT_PATH), EVENTS)
        self.meta_pub: Publisher = node.create_publisher(
            String, t(device, topics.FORESIGHT_META), EVENTS)
        self.markers_pub: Publisher = node.create_publisher(
            MarkerArray, t(device, topics.FORESIGHT_MARKERS), EVENTS)
        self.uncertainty_pub: Publisher = node.create_publisher(
            String, t(device, topics.FORESIGHT_UNCERTAINTY), EVENTS)
        self.overlay_pub: Publisher | None = None
        if node.config.publish_overlay:
            self.overlay_pub = node.create_publisher(
                CompressedImage, t(device, topics.FORESIGHT_OVERLAY), STREAM_PUB)
        self.subs = [
            node.create_subscription(PoseStamped, t(device, topics.ROBOT_BASE),
                                     self._on_robot_base, LATCHED),
            node.create_subscription(CameraInfo, t(device, topics.CAMERA_INFO),
                                     self._on_camera_info, LATCHED),
            node.create_subscription(String, t(device, topics.EPISODE), self._on_episode,
                                     EVENTS),
            node.create_subscription(Header, t(device, topics.INTERVENE), self._on_intervene,
                                     EVENTS),
            node.create_subscription(String, t(device, topics.SESSION), self._on_session,
                                     LATCHED),
        ]

    def _warn(self, what: str, exc: Exception) -> None:
        self._node.get_logger().warning(f'{self.device}: {what} ignored: {exc}',
                                        throttle_duration_sec=5.0)

    # -- callbacks (executor thread): convert, update the session, maybe submit ---------------
    def _on_robot_base(self, msg: PoseStamped) -> None:
        try:
            pose, _, _ = pose_of(msg)
        except WireError as exc:
            self._warn('robot_base', exc)
            return
        with self._node.lock:
            self.session.robot_base = pose

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            self.camera = camera_of(msg)
        except RobopocketError as exc:
            self._warn('camera_info', exc)

    def _on_episode(self, msg: String) -> None:
        try:
            event = event_from_msg(msg)
        except RobopocketError as exc:
            self._warn('episode event', exc)
            return
        with self._node.lock:
            self.session.on_episode(event)
            left = self._node.left_of(self.device)
            if left is not None and left is not self:
                left.session.on_episode(event)   # a take of either arm is the rig's take

    def _on_intervene(self, msg: Header) -> None:
        with self._node.lock:
            self._node.intervene(self)

    def _on_session(self, msg: String) -> None:
        try:
            meta = SessionMeta.from_json(msg.data)
        except RobopocketError as exc:
            self._warn('session', exc)
            return
        with self._node.lock:
            self._node.set_member(self.device, meta)

    def _frame(self, frame: TimedFrame) -> None:
        """A joined frame (under the node lock): maybe a query."""
        cfg = self._node.server.config
        horizon, dt = (cfg.exec_horizon, cfg.action_dt) if cfg else (8, 0.1)
        self._node.route(self, frame, self.session.on_frame(frame, horizon, dt))

    def submit(self, frame: TimedFrame, trigger: Trigger, rig: RigInput | None = None) -> None:
        """Hand a query to the worker (under the node lock); with no model yet, keep the
        trigger armed so the first frame after a model arrives fires."""
        if not self._node.server.ready:
            self.session.armed = trigger
            return
        query = self.session.start_query()
        self._node.server.submit(QueryRequest(self.device, query, trigger, frame,
                                              self.session.robot_base, rig=rig))

    # -- results (worker thread) ---------------------------------------------------------
    def publish(self, result: QueryResult, part: ArmForesight, rig: str | None = None,
                partner: str | None = None) -> None:
        """Publish this device's part of a query's answer (path, meta, markers, overlay);
        a rig query's names its rig and the other arm's device."""
        traj, frame = part.trajectory, part.frame
        key = frame.stamp_ns            # both halves carry it: the bridge pairs them by it
        meta = foresight_meta(result, part, rig, partner)
        self.meta_pub.publish(foresight_meta_to_msg(meta))
        self.path_pub.publish(trajectory_to_path(traj, stamp_ns=key))
        self.markers_pub.publish(trajectory_to_markers(traj, f'{self.device}/foresight', key,
                                                       spread=meta.spread))
        report = uncertainty_report(result, part)
        if report is not None:
            self.uncertainty_pub.publish(json_to_msg(report))
        if self.overlay_pub is not None and self.camera is not None and frame.jpeg:
            optical = camera_optical_pose(frame.tcp_pose, self._node.tcp_in_camera)
            try:
                jpeg = render_overlay(frame.jpeg, self.camera, optical, traj)
            except RobopocketError as exc:
                self._warn('overlay', exc)
                return
            self.overlay_pub.publish(compressed_to_msg(jpeg, key,
                                                       f'{self.device}/camera_optical'))


class _Rig:
    """ROS wiring of one rig: its world alignment and the pairing of its arms' frames."""

    def __init__(self, node: InferenceNode, name: str) -> None:
        self.name = name
        self.pairing = RigPairing()
        self.alignment: tuple[str, str, FloatArray] | None = None
        """(left device, right device, the right one's world in the left one's)."""
        self._node = node
        self.sub: Subscription | None = None
        try:
            self.sub = node.create_subscription(
                TransformStamped, topics.rig_topic(name, topics.RIG_RIGHT_IN_LEFT),
                self._on_alignment, LATCHED)
        except RobopocketError as exc:
            node.get_logger().error(f'rig {name!r}: no world alignment can be heard ({exc}); '
                                    'its arms are taken to share one world')

    def world(self, left: str, right: str) -> FloatArray | None:
        """The right arm's world in the left arm's, if an alignment of these two devices
        was heard (None: one shared world)."""
        if self.alignment is not None and self.alignment[:2] == (left, right):
            return self.alignment[2]
        return None

    def _on_alignment(self, msg: TransformStamped) -> None:
        log = self._node.get_logger()
        try:
            right_in_left, _, parent, child = transform_stamped_from_msg(msg)
        except RobopocketError as exc:
            log.warning(f'rig {self.name!r}: unusable world alignment ignored ({exc})',
                        throttle_duration_sec=5.0)
            return
        left, right = (frame.rpartition('/')[0] for frame in (parent, child))
        if (topics.device_world_frame(left), topics.device_world_frame(right)) != (parent, child):
            log.warning(f'rig {self.name!r}: world alignment {parent!r} -> {child!r} does not '
                        "join two devices' worlds (<device>/world); ignored",
                        throttle_duration_sec=5.0)
            return
        with self._node.lock:
            known = self.alignment is not None
            self.alignment = (left, right, right_in_left)
        if not known:
            log.info(f'rig {self.name!r}: world alignment of {right} in {left} heard')


class InferenceNode(Node):
    """Serves foresight to every phone from one model, swapped in as the trainer publishes."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_config(self, InferenceConfig, live=LIVE, apply=self._reconfigure)
        cfg = self.config
        if cfg.torch_threads > 0:
            torch.set_num_threads(cfg.torch_threads)
        # fail now, clearly: cuda asked for and absent, or a backend the device cannot run
        resolve_backend(cfg.backend, resolve_device(cfg.device))
        self.rules = cfg.rules
        self.tcp_in_camera = matrix_from_pose7(cfg.tcp_in_camera)
        self.lock = threading.Lock()
        self.need_image = True
        self.need_extras: tuple[str, ...] = ()
        self.devices: dict[str, _Device] = {}
        self.members: dict[str, tuple[str, Arm]] = {}
        """The rig and arm of each device that is a rig arm (from its ``session``)."""
        self.rigs: dict[str, _Rig] = {}
        self.unserved: dict[str, tuple[str, float]] = {}
        """Why a device's last trigger made no query (and when it was logged); cleared by
        its next query."""
        self.version_pub = self.create_publisher(String, topics.MODEL_VERSION, LATCHED)
        self._publish_version(ModelEvent(None, None))
        self._busy_pub = self.create_publisher(String, topics.INFERENCE_BUSY, EVENTS)
        self.host = PolicyHost(torch.get_num_threads()) if cfg.model_process else None
        self.server = InferenceServer(self._on_result, self._on_model, cfg.device,
                                      cfg.max_batch, check=self._can_serve,
                                      on_busy=self._publish_busy, backend=cfg.backend,
                                      samples=cfg.samples, seed=cfg.seed, host=self.host)
        self.server.start()
        self.create_subscription(UInt8MultiArray, topics.MODEL_CHECKPOINT, self._on_checkpoint,
                                 LATCHED)
        if cfg.checkpoint:
            path = FsPath(cfg.checkpoint).expanduser()
            try:
                self.server.load(path.read_bytes(), str(path))
            except OSError as exc:
                self.get_logger().error(f'cannot read checkpoint {path}: {exc.strerror}; '
                                        'waiting for /model/checkpoint')
        else:
            self.get_logger().info('no checkpoint: waiting for the trainer on '
                                   f'{topics.MODEL_CHECKPOINT}')
        watch_devices(self, cfg.discovery_period_s, self._on_topic, only=cfg.devices)

    def _on_topic(self, device: str, name: str, _topic: str, _types: list[str]) -> bool:
        if name == topics.TCP_POSE and device not in self.devices:
            self.devices[device] = _Device(self, device)
            self.get_logger().info(f'serving device {device}')
        if name.startswith(topics.EXTRAS_PREFIX):
            if device not in self.devices:
                return False                    # offered again once the device is served
            self.devices[device].intake.add_extras(name[len(topics.EXTRAS_PREFIX):])
        return True

    # -- rigs (executor thread, under the lock) ---------------------------------------------
    def set_member(self, device: str, meta: SessionMeta) -> None:
        """A device's session: it is an arm of its rig, or (``arm`` single, no rig) of
        none; a device that held that arm of the rig leaves it."""
        place = (meta.rig, meta.arm) if meta.rig_arm else None
        before = self.members.get(device)
        if place == before:
            return
        self.members.pop(device, None)
        for rig in {p[0] for p in (place, before) if p is not None}:
            if rig not in self.rigs:
                self.rigs[rig] = _Rig(self, rig)
            self.rigs[rig].pairing = RigPairing()      # its arms changed: pair afresh
        if place is not None:
            for other, held in list(self.members.items()):
                if held == place:
                    del self.members[other]
            self.members[device] = place
        self.get_logger().info(f'{device}: ' + (f'{place[1]} arm of rig {place[0]!r}'
                                                if place else 'in no rig'))

    def rig_arms(self, rig: str) -> dict[Arm, str]:
        """The devices of a rig by arm."""
        return {arm: device for device, (name, arm) in self.members.items() if name == rig}

    def _bimanual(self) -> tuple[str, ...]:
        """The arms the model serving next acts for (() for a single-arm model or none)."""
        cfg = self.server.config
        return () if cfg is None else cfg.observation.arms

    def route(self, dev: _Device, frame: TimedFrame, trigger: Trigger | None) -> None:
        """A device's complete frame and why its rules fire (None: they do not): its own
        query under a single-arm model (or none yet), its rig's pairing under a bimanual
        one."""
        arms = self._bimanual()
        if not arms:
            if trigger is not None:
                dev.submit(frame, trigger)
            return
        place = self.members.get(dev.device)
        if place is None:
            if trigger is not None:
                self._unserved(dev.device, f'the model acts for the arms {list(arms)} of a '
                               f'rig and {dev.device} is no arm of one (its session names no '
                               'rig, or arm single)')
            return
        rig, arm = self.rigs[place[0]], place[1]
        if arm == 'right':
            if trigger is not None and 'left' not in self.rig_arms(rig.name):
                self._unserved(dev.device, f'rig {rig.name}: no phone is connected as its '
                               "left arm, whose frames schedule the rig's queries")
            pairing = rig.pairing.on_right(frame)
        else:
            pairing = rig.pairing.on_left(frame, trigger)
        if pairing is not None:
            self._rig_query(rig, pairing)

    def left_of(self, device: str) -> _Device | None:
        """Under a bimanual model, the left arm of the device's rig, whose session schedules
        the rig's queries (None: a single-arm model, no rig, or no left arm)."""
        place = self.members.get(device) if self._bimanual() else None
        if place is None:
            return None
        return self.devices.get(self.rig_arms(place[0]).get('left', ''))

    def intervene(self, dev: _Device) -> None:
        """The button of ``dev``: a query from the latest frame now; a rig arm's fires its
        rig's query from the left arm's latest frame."""
        target = self.left_of(dev.device) or dev
        trigger = target.session.on_intervene()
        if trigger is not None and target.session.latest is not None:
            self.route(target, target.session.latest, trigger)

    def _rig_query(self, rig: _Rig, pairing: Pairing) -> None:
        """Submit a rig's query of a decided pairing, or say why there is none (the left
        arm's trigger stays armed: its next frame tries again)."""
        arms = self.rig_arms(rig.name)
        left = self.devices.get(arms.get('left', ''))
        right = self.devices.get(arms.get('right', ''))
        if left is None:
            return
        if right is None or pairing.right is None:
            self._unserved(left.device, f'rig {rig.name}: ' + (
                'no phone is connected as its right arm' if right is None else pairing.reason))
            left.session.armed = left.session.armed or pairing.trigger
            return
        self.unserved.pop(left.device, None)
        left.submit(pairing.left, pairing.trigger, RigInput(
            rig.name, ArmInput(left.device, pairing.left, left.session.robot_base),
            ArmInput(right.device, pairing.right, right.session.robot_base),
            rig.world(left.device, right.device)))

    def _unserved(self, device: str, reason: str) -> None:
        now = time.monotonic()
        last = self.unserved.get(device)
        if last is None or last[0] != reason or now - last[1] > UNSERVED_LOG_PERIOD_S:
            self.get_logger().warning(f'{device}: no query: {reason}')
            self.unserved[device] = (reason, now)

    def _reconfigure(self, config: InferenceConfig) -> None:
        """Apply the LIVE parameters."""
        tcp_in_camera = matrix_from_pose7(config.tcp_in_camera)
        with self.lock:
            self.config, self.rules, self.tcp_in_camera = config, config.rules, tcp_in_camera
            for dev in self.devices.values():
                dev.session.rules = config.rules

    def _on_checkpoint(self, msg: UInt8MultiArray) -> None:
        try:
            data = checkpoint_from_msg(msg)
        except RobopocketError as exc:
            self.get_logger().error(f'checkpoint message rejected: {exc}')
            return
        self.server.load(data, topics.MODEL_CHECKPOINT)

    # -- worker / loader thread callbacks ----------------------------------------------------
    def _can_serve(self, config: PolicyConfig) -> str | None:
        """Why nothing live can feed a new model's observation (None: something can, or
        nothing is live to tell): a stream it needs has no publisher, or an extras stream
        sends another number of values than the model takes. A single-arm model needs one
        such device; a bimanual one a rig whose live arms all send it (no rig live yet is
        fine)."""
        with self.lock:
            if config.observation.arms:
                units = {f'rig {rig}': list(self.rig_arms(rig).values()) for rig in self.rigs}
            else:
                units = {device: [device] for device in self.devices}
        lacks = []
        for name, devices in units.items():
            live = {device: missing for device in devices
                    if (missing := self._lacks(device, config)) is not None}
            if not live:
                continue                          # gone or idle: it cannot tell
            wanting = [f'{device} lacks {", ".join(missing)}'
                       for device, missing in live.items() if missing]
            if not wanting:
                return None
            lacks.append('; '.join(wanting) if name in devices
                         else f'{name}: {"; ".join(wanting)}')
        if not lacks:
            return None
        kind = 'rig' if config.observation.arms else 'device'
        return f'no {kind} sends what this model observes: {"; ".join(lacks)}'

    def _lacks(self, device: str, config: PolicyConfig) -> list[str] | None:
        """The streams a live device lacks of what ``config`` observes (None: not live)."""
        dev = self.devices.get(device)
        if dev is None or not self.count_publishers(topics.device_topic(device,
                                                                        topics.TCP_POSE)):
            return None
        obs = config.observation
        needed = ([topics.IMAGE] if obs.image_size is not None else []) + [
            topics.EXTRAS_PREFIX + name for name in obs.extras]
        missing = [name for name in needed
                   if not self.count_publishers(topics.device_topic(device, name))]
        with self.lock:
            latest = dev.session.latest
        sent = {} if latest is None else latest.extras
        return missing + [f'{topics.EXTRAS_PREFIX}{name} of {size} values (it sends '
                          f'{sent[name].size})' for name, size in config.extras_dims.items()
                          if name in obs.extras and name in sent and sent[name].size != size]

    def _publish_busy(self, queries: int) -> None:
        self._busy_pub.publish(json_to_msg({'node': self.get_fully_qualified_name(),
                                            'queries': queries}))

    def _on_result(self, result: QueryResult) -> None:
        """Publish every device's foresight of a query, unless a newer query of its
        (left) device superseded it."""
        request, traj = result.request, result.trajectory
        dev = self.devices.get(request.device)
        if dev is None:
            return
        plan = None if traj is None else Plan(request.query, request.frame.stamp_ns, traj)
        with self.lock:
            current = dev.session.finish_query(request.query, plan,
                                               request.trigger)  # type: ignore[arg-type]
        if not current:
            return
        rig = None if request.rig is None else request.rig.rig
        devices = [part.device for part in result.foresights]
        for part in result.foresights:
            target = self.devices.get(part.device)
            partner = next((d for d in devices if d != part.device), None)
            if target is not None:
                target.publish(result, part, rig, partner if rig else None)

    def _on_model(self, event: ModelEvent) -> None:
        if event.rejected is not None:
            self.get_logger().error(f'rejected checkpoint from {event.source}: '
                                    f'{event.rejected}; still serving {event.version}')
        else:
            self.get_logger().info(f'now serving model {event.version} '
                                   f'(was {event.previous})')
            cfg = self.server.config
            with self.lock:
                self.need_image = cfg is None or cfg.observation.image_size is not None
                self.need_extras = () if cfg is None else tuple(cfg.observation.extras)
                for dev in self.devices.values():
                    dev.session.join.need_image = self.need_image
                    dev.session.join.need_extras = self.need_extras
        self._publish_version(event)

    def _publish_version(self, event: ModelEvent) -> None:
        self.version_pub.publish(json_to_msg({'version': event.version,
                                              'previous': event.previous,
                                              'rejected': event.rejected}))

    def destroy_node(self) -> None:
        """Stop the worker threads and the model process, then the node."""
        self.server.stop()
        if self.host is not None:
            self.host.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the inference node."""
    run_node(InferenceNode, args)


__all__ = ['InferenceConfig', 'InferenceNode', 'main']

if __name__ == '__main__':
    main()
