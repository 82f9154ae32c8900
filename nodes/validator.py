"""Validator node: tracking quality and IK feasibility of every device's frames.

One node serves the whole fleet: a timer looks for ``/<device>/tcp_pose`` topics and
subscribes each new device's tcp_pose, tracking, gripper and robot_base (or only the devices
in the ``devices`` parameter). The node kit's frame intake joins a frame's pose, gripper and
tracking by their common stamp (the ``exact`` join; tracking once the device has sent one,
so a source without tracking, such as a simulated recording, is still checked); callbacks
only queue; a frame given up incomplete gets an ``incomplete_frame`` verdict. A worker
thread runs the checks and publishes ``/<device>/validity`` (one DiagnosticStatus per frame)
and ``/<device>/robot/joint_states`` (the IK solution). The robot's URDF is latched on
``/robot_description`` at start, so RViz and Foxglove can draw the virtual robot.

Devices whose episode events name a ``rig`` and an arm (``left`` / ``right``) are paired:
once the rig's world alignment (``/rig/<rig>/right_world_in_left``) has arrived, each
frame of one arm is also checked against the other arm's latest frame
(``robopocket_ros.validator.two_arm``); the rig's two-arm URDF and joint states are published on
``/rig/<rig>/robot_description`` and ``/rig/<rig>/joint_states``.
"""

from __future__ import annotations

import queue
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.domain.events import Arm
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.domain.verdict import Verdict, add_check
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.kinematics import FeasibilityConfig, RobotModel
from robopocket_ros.kinematics.rig_urdf import rig_urdf
from robopocket_ros.msg_adapters.diagnostics import verdicts_to_array
from robopocket_ros.msg_adapters.events import event_from_msg
from robopocket_ros.msg_adapters.gripper import joints_to_msg
from robopocket_ros.msg_adapters.transform import transform_stamped_from_msg
from robopocket_ros.nodes.kit.graph import watch_devices
from robopocket_ros.nodes.kit.intake import FrameIntake
from robopocket_ros.nodes.kit.parameters import declare_config
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_PUB
from robopocket_ros.nodes.kit.worker import NodeWorker
from robopocket_ros.tracking import TrackingConfig
from robopocket_ros.util.config_meta import setting
from robopocket_ros.util.paths import config_file
from robopocket_ros.validator.defaults import DEFAULT_URDF, default_feasibility
from robopocket_ros.validator.device import BAD_POSE, DeviceValidator
from robopocket_ros.validator.two_arm import ARM_PREFIXES, RigCheck, RigCheckConfig, other_arm
from robopocket_ros.wire import topics
from robopocket_ros.wire.decode import pose_of
from robopocket_ros.wire.errors import PartError, WireError
from robopocket_ros.wire.join import FrameJoin
from robopocket_ros.wire.topics import GRIPPER_STROKE_M

NODE_NAME = 'validator'
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
WRONG_FRAME = 'wrong_frame'
OVERLOADED = 'validator_overloaded'
INCOMPLETE = 'incomplete_frame'


@dataclass
class ValidatorConfig:
    """Parameters of the validator node (defaults also in config/validator.yaml)."""

    devices: list[str] = setting(
        [], 'check only these devices; empty: every device that publishes /<device>/tcp_pose')
    discovery_period_s: float = setting(
        1.0, 'how often to look for new devices (s)', range=(0.05, 60.0))
    queue_size: int = setting(
        480, 'frames waiting for the worker, all devices together; beyond it a frame gets a '
        'validator_overloaded verdict without checks', range=(1, 100000))
    urdf_path: str = setting('', f'robot description; empty: config/{DEFAULT_URDF}')
    base_frame: str = setting('base_link', 'URDF frame of the robot base (fixed to the root)')
    tip_frame: str = setting('tcp', 'URDF frame of the tool centre point')
    tip_offset: list[float] = setting(
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        'extra TCP pose in tip_frame, [x, y, z, qx, qy, qz, qw] (e.g. a longer adapter)')
    robot_base: list[float] = setting(
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        'robot base pose in world [x, y, z, qx, qy, qz, qw] until the phone sends robot_base')
    gripper_max_width: float = setting(GRIPPER_STROKE_M, 'gripper stroke (m); wider is flagged',
                                       range=(0.0, 1.0))
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    feasibility: FeasibilityConfig = field(default_factory=default_feasibility)
    rig: RigCheckConfig = field(default_factory=RigCheckConfig)


LIVE = frozenset({'tracking', 'feasibility', 'gripper_max_width', 'rig'})
"""Parameters applied while running: the thresholds, from the next frame of every device."""


def load_model(config: ValidatorConfig) -> RobotModel:
    """The robot model the config names."""
    urdf = Path(config.urdf_path) if config.urdf_path else config_file(DEFAULT_URDF)
    return RobotModel(urdf, config.base_frame, config.tip_frame,
                      matrix_from_pose7(config.tip_offset))


def device_validator(device: str, model: RobotModel, config: ValidatorConfig) -> DeviceValidator:
    """The core validator of one device, configured from the node parameters."""
    return DeviceValidator(device, model, config.tracking, config.feasibility,
                           matrix_from_pose7(config.robot_base), config.gripper_max_width)


@dataclass(frozen=True)
class _Check:
    """A joined frame of a device, for the worker to check."""

    device: str
    frame: TimedFrame

    @property
    def stamp_ns(self) -> int:
        return self.frame.stamp_ns


@dataclass(frozen=True)
class _Base:
    device: str
    pose: np.ndarray


@dataclass(frozen=True)
class _Reject:
    device: str
    stamp_ns: int
    reason: str


_Job = _Check | _Base | _Reject | None


@dataclass(frozen=True)
class _RigTopics:
    description: Publisher
    joints: Publisher
    alignment: Subscription


@dataclass
class _Device:
    """Per-device state: the core validator (worker-owned, under ``lock``), the frame
    intake (executor-owned) and the topics."""

    validator: DeviceValidator
    validity_pub: Publisher
    joints_pub: Publisher
    intake: FrameIntake
    subscriptions: list[Subscription] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


class ValidatorNode(Node):
    """Checks every device's frames and publishes verdicts and IK joint states."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)  # type: ignore[arg-type]
        self.config = declare_config(self, ValidatorConfig, live=LIVE,
                                     apply=self._reconfigure)
        self.model = load_model(self.config)
        device_validator('probe', self.model, self.config)  # fail fast on a bad config
        self._urdf = self.model.urdf_path.read_text('utf8')
        self.description_pub = self.create_publisher(String, topics.ROBOT_DESCRIPTION, LATCHED)
        self.description_pub.publish(String(data=self._urdf))
        self._devices: dict[str, _Device] = {}
        self._rigs = RigCheck(self.model, self.config.rig)
        self._rig_lock = threading.Lock()   # _rigs and _rig_topics: executor and worker
        self._rig_topics: dict[str, _RigTopics] = {}
        self._queue: queue.Queue[_Job] = queue.Queue(maxsize=self.config.queue_size)
        self._worker = NodeWorker(self.get_logger(), 'validator-worker',
                                  lambda _: self._work(), lambda: self._queue.put(None)).start()
        for device in self.config.devices:
            self._add_device(device)
        if not self.config.devices:
            watch_devices(self, self.config.discovery_period_s, self._on_topic)
        self.get_logger().info(
            f'validating {self.config.devices or "every device"} with {self.model.urdf_path} '
            f'({self.config.base_frame} -> {self.config.tip_frame}, '
            f'{self.model.nq} joints)')

    @property
    def devices(self) -> tuple[str, ...]:
        """The devices being checked."""
        return tuple(self._devices)

    @property
    def rigs(self) -> dict[str, dict[Arm, str]]:
        """The rigs paired so far: the device of each arm, by rig."""
        with self._rig_lock:
            return self._rigs.rigs

    def _on_topic(self, device: str, name: str, _topic: str, types: list[str]) -> bool:
        if name != topics.TCP_POSE:
            return True
        if POSE_TYPE in types and device not in self._devices:
            self._add_device(device)
        return device in self._devices

    def _reconfigure(self, config: ValidatorConfig) -> None:
        """Apply new thresholds (LIVE) from every device's next frame."""
        device_validator('probe', self.model, config)  # refuses what the checks cannot use
        with self._rig_lock:
            self._rigs.configure(config.rig)
        self.config = config
        for entry in list(self._devices.values()):
            with entry.lock:
                entry.validator.configure(config.tracking, config.feasibility,
                                          config.gripper_max_width)

    def _add_device(self, device: str) -> None:
        validity = self.create_publisher(
            DiagnosticArray, topics.device_topic(device, topics.VALIDITY), EVENTS)
        joints = self.create_publisher(
            JointState, topics.device_topic(device, topics.JOINT_STATES), STREAM_PUB)
        # Tracking once the device has sent one, so a source without tracking is checked.
        intake = FrameIntake(
            self, device, FrameJoin('exact'), lambda frame: self._put(_Check(device, frame)),
            ('tcp_pose', 'tracking', 'gripper'), world_only=True, tracking_once_heard=True,
            on_bad=lambda exc: self._on_bad(device, exc),
            on_dropped=lambda stamps: self._on_dropped(device, stamps))
        entry = _Device(device_validator(device, self.model, self.config), validity, joints,
                        intake)
        entry.subscriptions = [
            self.create_subscription(
                PoseStamped, topics.device_topic(device, topics.ROBOT_BASE),
                lambda msg: self._on_robot_base(device, msg), LATCHED),
            self.create_subscription(
                String, topics.device_topic(device, topics.EPISODE),
                lambda msg: self._on_episode(device, msg), EVENTS),
        ]
        self._devices[device] = entry
        self.get_logger().info(f'checking device {device!r}')

    # Callbacks: convert and queue, nothing heavier. ------------------------------------------

    def _on_bad(self, device: str, exc: PartError) -> None:
        """An unusable tcp_pose still gets a verdict."""
        if exc.kind == 'tcp_pose':
            self._put(_Reject(device, exc.stamp_ns, WRONG_FRAME if exc.wrong_frame
                              else BAD_POSE))

    def _on_dropped(self, device: str, stamps: list[int]) -> None:
        """A verdict for every frame the join gave up."""
        for stamp_ns in stamps:
            self._put(_Reject(device, stamp_ns, INCOMPLETE))

    def _on_robot_base(self, device: str, msg: PoseStamped) -> None:
        try:
            pose, _, frame_id = pose_of(msg)
        except WireError as exc:
            self.get_logger().error(f'{device}: unusable robot_base, keeping the old one ({exc})')
            return
        if frame_id != topics.WORLD_FRAME:
            self.get_logger().error(
                f'{device}: robot_base is in frame {frame_id!r}, expected '
                f'{topics.WORLD_FRAME!r}; keeping the old one')
            return
        self._put(_Base(device, pose))

    def _on_episode(self, device: str, msg: String) -> None:
        """Learn the device's rig and arm (its hello's, which every episode event carries)."""
        try:
            event = event_from_msg(msg)
        except RobopocketError as exc:
            self.get_logger().warning(f'{device}: unusable episode event ({exc})',
                                      throttle_duration_sec=5.0)
            return
        with self._rig_lock:
            changed = self._rigs.assign(device, event.rig, event.arm)
            partner_arm = other_arm(event.arm)
            if event.rig and partner_arm and event.partner in self._devices:
                # The bridge names the other arm's phone, which takes part in the take.
                changed |= self._rigs.assign(event.partner, event.rig, partner_arm)
            for rig in sorted(changed):
                self._open_rig(rig)
                self._publish_rig(rig)
            place = self._rigs.rig_of(device)
        if changed:
            self.get_logger().info(f'{device}: ' + (
                f'{place[1]} arm of rig {place[0]!r}' if place else 'in no rig'))

    def _open_rig(self, rig: str) -> None:
        """The rig's topics, at its first device (executor thread, under ``_rig_lock``)."""
        if rig in self._rig_topics:
            return
        try:
            self._rig_topics[rig] = _RigTopics(
                self.create_publisher(String, topics.rig_topic(
                    rig, topics.RIG_ROBOT_DESCRIPTION), LATCHED),
                self.create_publisher(JointState, topics.rig_topic(
                    rig, topics.RIG_JOINT_STATES), STREAM_PUB),
                self.create_subscription(
                    TransformStamped, topics.rig_topic(rig, topics.RIG_RIGHT_IN_LEFT),
                    lambda msg: self._on_alignment(rig, msg), LATCHED))
        except RobopocketError as exc:
            self.get_logger().error(f'rig {rig!r}: no rig topics ({exc})')

    def _on_alignment(self, rig: str, msg: TransformStamped) -> None:
        """The rig's world alignment: the right arm's world in the left arm's."""
        try:
            right_in_left, _, parent, child = transform_stamped_from_msg(msg)
        except RobopocketError as exc:
            self.get_logger().warning(f'rig {rig!r}: unusable world alignment ({exc})',
                                      throttle_duration_sec=5.0)
            return
        left, right = (frame.rpartition('/')[0] for frame in (parent, child))
        if (topics.device_world_frame(left), topics.device_world_frame(right)) != (parent, child):
            self.get_logger().warning(
                f'rig {rig!r}: world alignment {parent!r} -> {child!r} does not join two '
                "devices' worlds (<device>/world)", throttle_duration_sec=5.0)
            return
        with self._rig_lock:
            self._rigs.align(rig, left, right, right_in_left)
            self._publish_rig(rig)

    def _publish_rig(self, rig: str) -> None:
        """Latch the rig's two-arm URDF, each arm at its device's robot base in the rig's
        world (under ``_rig_lock``; an arm whose world is not aligned stands where its
        phone placed it in its own world)."""
        rig_pubs = self._rig_topics.get(rig)
        if rig_pubs is None:
            return
        mounts = {}
        for arm, device in sorted(self._rigs.arms(rig).items()):
            world = self._rigs.world_of(device)
            mounts[ARM_PREFIXES[arm]] = ((np.eye(4) if world is None else world)
                                         @ self._devices[device].validator.robot_base
                                         @ self.model.root_in_base)
        try:
            text = rig_urdf(self._urdf, mounts, f'rig_{rig}')
        except RobopocketError as exc:
            self.get_logger().error(f'rig {rig!r}: no robot description ({exc})')
            return
        rig_pubs.description.publish(String(data=text))

    def _put(self, job: _Check | _Base | _Reject) -> None:
        if isinstance(job, _Base):
            try:
                self._queue.put(job, timeout=1.0)  # rare and must not be lost: wait for room
            except queue.Full:
                # The worker is stuck: apply it here rather than lose it (frames still
                # queued are then checked against the new base).
                entry = self._devices[job.device]
                with entry.lock:
                    entry.validator.set_robot_base(job.pose)
                self.get_logger().warning(f'{job.device}: robot base placed while the queue '
                                          'was full')
            return
        try:
            self._queue.put_nowait(job)
        except queue.Full:
            # Never drop a frame silently: it gets a verdict, unchecked.
            self.get_logger().warning(
                f'validator queue full ({self.config.queue_size} frames): frames are marked '
                f'{OVERLOADED} unchecked', throttle_duration_sec=5.0)
            self._publish(self._verdict(_Reject(job.device, job.stamp_ns, OVERLOADED)))

    # Worker thread. ---------------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            try:
                if isinstance(job, _Base):
                    entry = self._devices[job.device]
                    with entry.lock:
                        entry.validator.set_robot_base(job.pose)
                    with self._rig_lock:
                        place = self._rigs.rig_of(job.device)
                        if place is not None:
                            self._publish_rig(place[0])
                    self.get_logger().info(f'{job.device}: robot base placed')
                    continue
                self._publish(self._verdict(job))
            except Exception as exc:  # the worker must survive any one bad frame
                self.get_logger().error(f'{job.device}: check failed: {exc!r}')

    def _verdict(self, job: _Check | _Reject) -> Verdict:
        entry = self._devices[job.device]
        with entry.lock:
            if isinstance(job, _Reject):
                return entry.validator.reject(job.stamp_ns, job.reason)
            frame = job.frame
            verdict = entry.validator.check(frame.tcp_pose, frame.stamp_ns, frame.tracking,
                                            frame.features, frame.gripper_width)
            with self._rig_lock:
                part = self._rigs.check(job.device, verdict, frame.tcp_pose,
                                        entry.validator.robot_base)
        return verdict if part is None else add_check(verdict, part)

    def _publish(self, verdict: Verdict) -> None:
        entry = self._devices[verdict.device]
        entry.validity_pub.publish(verdicts_to_array([verdict], verdict.stamp_ns))
        if verdict.joints is None:
            return
        names = self.model.joint_names
        entry.joints_pub.publish(joints_to_msg(names, verdict.joints, verdict.stamp_ns))
        with self._rig_lock:
            place = self._rigs.rig_of(verdict.device)
            rig_pubs = self._rig_topics.get(place[0]) if place is not None else None
        if place is not None and rig_pubs is not None:
            prefix = ARM_PREFIXES[place[1]]
            rig_pubs.joints.publish(joints_to_msg([prefix + n for n in names], verdict.joints,
                                                  verdict.stamp_ns))

    def destroy_node(self) -> None:
        """Stop the worker (it finishes the frames already queued), then the node."""
        self._worker.stop(5.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the validator node; a configuration it cannot use exits with status 2."""
    from robopocket_ros.nodes.kit.runner import run_node

    try:
        run_node(ValidatorNode, args)
    except (RobopocketError, FileNotFoundError) as exc:
        print(f'validator: {exc}', file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == '__main__':
    main()
