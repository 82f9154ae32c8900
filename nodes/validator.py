"""Validator node: tracking quality and IK feasibility of every device's frames.

One node serves the whole fleet: a timer looks for ``/<device>/tcp_pose`` topics and
subscribes each new device's tcp_pose, tracking, gripper and robot_base (or only the devices
in the ``devices`` parameter). Callbacks only convert, join a frame's pose, tracking and
gripper by their common stamp (the frame contract's ``exact`` join) and queue; a frame given
up incomplete gets an ``incomplete_frame`` verdict. A worker thread runs the checks and
publishes ``/<device>/validity`` (one DiagnosticStatus per frame) and
``/<device>/robot/joint_states`` (the IK solution).
"""

from __future__ import annotations

import queue
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from sensor_msgs.msg import JointState

from msg_adapters.diagnostics import verdicts_to_array
from msg_adapters.gripper import joints_to_msg
from nodes.parameters import declare_config, param
from nodes.qos import EVENTS, LATCHED, STREAM_PUB, STREAM_SUB
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.kinematics import FeasibilityConfig, IkConfig, RobotModel
from robopocket_ros.observation import TimedFrame
from robopocket_ros.paths import config_file
from robopocket_ros.tracking import TrackingConfig
from robopocket_ros.validation import BAD_POSE, DeviceValidator
from robopocket_ros.verdict import Verdict
from robopocket_ros.wire import topics
from robopocket_ros.wire.decode import gripper_of, pose_of, stamp_of, tracking_of
from robopocket_ros.wire.join import FrameJoin

NODE_NAME = 'validator'
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
WRONG_FRAME = 'wrong_frame'
OVERLOADED = 'validator_overloaded'
INCOMPLETE = 'incomplete_frame'
DEFAULT_URDF = 'rizon4_robotiq.urdf'
RIZON4_HOME = [0.0, -0.69813, 0.0, 1.570796, 0.0, 0.69813, 0.0]


@dataclass
class ValidatorConfig:
    """Parameters of the validator node (defaults also in config/validator.yaml)."""

    devices: list[str] = param(
        [], 'check only these devices; empty: every device that publishes /<device>/tcp_pose')
    discovery_period_s: float = param(
        1.0, 'how often to look for new devices (s)', range=(0.05, 60.0))
    queue_size: int = param(
        480, 'frames waiting for the worker, all devices together; beyond it a frame gets a '
        'validator_overloaded verdict without checks', range=(1, 100000))
    urdf_path: str = param('', f'robot description; empty: config/{DEFAULT_URDF}')
    base_frame: str = param('base_link', 'URDF frame of the robot base (fixed to the root)')
    tip_frame: str = param('tcp', 'URDF frame of the tool centre point')
    tip_offset: list[float] = param(
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        'extra TCP pose in tip_frame, [x, y, z, qx, qy, qz, qw] (e.g. a longer adapter)')
    seed_joints: list[float] = param(
        list(RIZON4_HOME), 'joints a cold IK solve starts from (rad); empty: zeros')
    robot_base: list[float] = param(
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        'robot base pose in world [x, y, z, qx, qy, qz, qw] until the phone sends robot_base')
    min_features: int = param(30, 'feature count below which tracking is flagged',
                              range=(0, 100000))
    features_clear: int = param(45, 'feature count that clears a low-feature flag',
                                range=(0, 100000))
    max_position_jump_m: float = param(
        0.02, 'distance from the constant-velocity prediction that is a jump (m)',
        range=(1e-4, 10.0))
    max_acceleration: float = param(
        15.0, 'acceleration between adjacent frames that is a spike (m/s²)', range=(0.1, 1e4))
    max_speed: float = param(2.5, 'TCP speed limit (m/s)', range=(0.01, 100.0))
    max_angular_speed: float = param(8.0, 'TCP angular speed limit (rad/s)',
                                     range=(0.01, 1000.0))
    max_angular_velocity_jump: float = param(
        10.0, 'change of angular velocity between adjacent frames that is a jump (rad/s)',
        range=(0.01, 1e4))
    speed_clear_ratio: float = param(
        0.8, 'a speed flag clears below this fraction of the limit', range=(0.01, 1.0))
    max_frame_gap_s: float = param(
        0.1, 'stamp gap that counts as dropped frames (s)', range=(0.001, 60.0))
    enter_frames: int = param(
        2, 'consecutive bad frames before low features or a speed limit is flagged',
        range=(1, 1000))
    tracking_hold_frames: int = param(
        3, 'frames still flagged after ARKit tracking is normal again', range=(0, 1000))
    workspace_center: list[float] = param(
        [0.0, 0.0, 0.365], 'centre of the reach sphere in the base frame (m)')
    workspace_radius: float = param(
        0.89, 'reach sphere radius (m) for workspace_frame; 0 disables', range=(0.0, 100.0))
    workspace_frame: str = param('flange', 'frame whose origin must lie in the reach sphere')
    unreachable_position_m: float = param(
        0.005, 'IK position residual above which a pose is unreachable (m)',
        range=(1e-5, 1.0))
    unreachable_rotation_rad: float = param(
        0.035, 'IK rotation residual above which a pose is unreachable (rad)',
        range=(1e-5, 3.2))
    joint_limit_margin: float = param(
        0.1, 'distance to a joint limit that is flagged (rad or m)', range=(0.0, 3.2))
    singularity_warn: float = param(
        17.0, 'Jacobian condition number that warns (near_singularity)', range=(1.0, 1e9))
    singularity_error: float = param(
        30.0, 'Jacobian condition number that invalidates (singularity)', range=(1.0, 1e9))
    characteristic_length: float = param(
        0.4, 'length (m) scaling the rotation rows of the Jacobian and of the IK error',
        range=(1e-3, 100.0))
    velocity_scale: float = param(
        1.0, 'fraction of the URDF joint velocity limits that consecutive solutions may use',
        range=(0.01, 10.0))
    max_velocity_dt_s: float = param(
        0.2, 'joint velocities are not checked across a longer stamp gap (s)',
        range=(0.001, 60.0))
    ik_max_iterations: int = param(10, 'DLS iterations per warm-started frame',
                                   range=(1, 1000))
    ik_cold_iterations: int = param(
        100, 'DLS iterations from the seed (first frame, or retry)', range=(1, 10000))
    ik_cold_retry_every: int = param(
        10, 'while a pose stays unreachable, retry from the seed every this many frames',
        range=(1, 10000))
    ik_damping: float = param(1e-3, 'DLS damping λ (m)', range=(0.0, 1.0))
    gripper_max_width: float = param(0.085, 'gripper stroke (m); wider is flagged',
                                     range=(0.0, 1.0))


def load_model(config: ValidatorConfig) -> RobotModel:
    """The robot model the config names."""
    urdf = Path(config.urdf_path) if config.urdf_path else config_file(DEFAULT_URDF)
    return RobotModel(urdf, config.base_frame, config.tip_frame,
                      matrix_from_pose7(config.tip_offset))


def device_validator(device: str, model: RobotModel, config: ValidatorConfig) -> DeviceValidator:
    """The core validator of one device, configured from the node parameters."""
    c = config
    tracking = TrackingConfig(
        min_features=c.min_features, features_clear=c.features_clear,
        max_position_jump_m=c.max_position_jump_m, max_acceleration=c.max_acceleration,
        max_speed=c.max_speed, max_angular_speed=c.max_angular_speed,
        max_angular_velocity_jump=c.max_angular_velocity_jump,
        speed_clear_ratio=c.speed_clear_ratio, max_frame_gap_s=c.max_frame_gap_s,
        enter_frames=c.enter_frames, tracking_hold_frames=c.tracking_hold_frames)
    if len(c.workspace_center) != 3:
        raise ValueError(f'workspace_center must be [x, y, z], got {c.workspace_center}')
    x, y, z = (float(v) for v in c.workspace_center)
    feasibility = FeasibilityConfig(
        workspace_center=(x, y, z), workspace_radius=c.workspace_radius,
        workspace_frame=c.workspace_frame, position_tolerance=c.unreachable_position_m,
        rotation_tolerance=c.unreachable_rotation_rad,
        joint_limit_margin=c.joint_limit_margin, singularity_warn=c.singularity_warn,
        singularity_error=c.singularity_error, velocity_scale=c.velocity_scale,
        max_velocity_dt_s=c.max_velocity_dt_s, cold_iterations=c.ik_cold_iterations,
        cold_retry_every=c.ik_cold_retry_every,
        seed=tuple(c.seed_joints),
        ik=IkConfig(max_iterations=c.ik_max_iterations, damping=c.ik_damping,
                    characteristic_length=c.characteristic_length))
    return DeviceValidator(device, model, tracking, feasibility,
                           matrix_from_pose7(c.robot_base), c.gripper_max_width)


def _stamp_or_zero(header: object) -> int:
    """The stamp of a header, or 0 where the stamp itself is unusable."""
    try:
        return stamp_of(header)
    except ValueError:
        return 0


@dataclass(frozen=True)
class _Frame:
    device: str
    pose: np.ndarray
    stamp_ns: int
    state: str | None
    features: int | None
    gripper_width: float | None


@dataclass(frozen=True)
class _Base:
    device: str
    pose: np.ndarray


@dataclass(frozen=True)
class _Reject:
    device: str
    stamp_ns: int
    reason: str


_Job = _Frame | _Base | _Reject | None


@dataclass
class _Device:
    """Per-device state: the core validator (worker-owned, under ``lock``), the frame join
    (executor-owned) and the topics."""

    validator: DeviceValidator
    validity_pub: Publisher
    joints_pub: Publisher
    subscriptions: list[Subscription] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    join: FrameJoin = field(default_factory=lambda: FrameJoin('exact', need_tracking=True))


class ValidatorNode(Node):
    """Checks every device's frames and publishes verdicts and IK joint states."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)  # type: ignore[arg-type]
        self.config = declare_config(self, ValidatorConfig)
        self.model = load_model(self.config)
        device_validator('probe', self.model, self.config)  # fail fast on a bad config
        self._devices: dict[str, _Device] = {}
        self._queue: queue.Queue[_Job] = queue.Queue(maxsize=self.config.queue_size)
        self._worker = threading.Thread(target=self._work, name='validator-worker',
                                        daemon=True)
        self._worker.start()
        for device in self.config.devices:
            self._add_device(device)
        self._timer = self.create_timer(self.config.discovery_period_s, self._discover)
        self.get_logger().info(
            f'validating {self.config.devices or "every device"} with {self.model.urdf_path} '
            f'({self.config.base_frame} -> {self.config.tip_frame}, '
            f'{self.model.nq} joints)')

    @property
    def devices(self) -> tuple[str, ...]:
        """The devices being checked."""
        return tuple(self._devices)

    def _discover(self) -> None:
        if self.config.devices:
            return
        for name, types in self.get_topic_names_and_types():
            split = topics.split_device_topic(name)
            if split is None or split[1] != topics.TCP_POSE or POSE_TYPE not in types:
                continue
            if split[0] not in self._devices:
                self._add_device(split[0])

    def _add_device(self, device: str) -> None:
        validity = self.create_publisher(
            DiagnosticArray, topics.device_topic(device, topics.VALIDITY), EVENTS)
        joints = self.create_publisher(
            JointState, topics.device_topic(device, topics.JOINT_STATES), STREAM_PUB)
        entry = _Device(device_validator(device, self.model, self.config), validity, joints)
        entry.subscriptions = [
            self.create_subscription(
                PoseStamped, topics.device_topic(device, topics.TCP_POSE),
                lambda msg: self._on_pose(device, msg), STREAM_SUB),
            self.create_subscription(
                DiagnosticStatus, topics.device_topic(device, topics.TRACKING),
                lambda msg: self._on_tracking(device, msg), STREAM_SUB),
            self.create_subscription(
                JointState, topics.device_topic(device, topics.GRIPPER),
                lambda msg: self._on_gripper(device, msg), STREAM_SUB),
            self.create_subscription(
                PoseStamped, topics.device_topic(device, topics.ROBOT_BASE),
                lambda msg: self._on_robot_base(device, msg), LATCHED),
        ]
        self._devices[device] = entry
        self.get_logger().info(f'checking device {device!r}')

    # Callbacks: convert and queue, nothing heavier. ------------------------------------------

    def _on_pose(self, device: str, msg: PoseStamped) -> None:
        try:
            pose, stamp_ns, frame_id = pose_of(msg)
        except ValueError as exc:
            self.get_logger().warning(f'{device}: unusable tcp_pose ({exc})',
                                      throttle_duration_sec=5.0)
            self._put(_Reject(device, _stamp_or_zero(msg.header), BAD_POSE))
            return
        if frame_id != topics.WORLD_FRAME:
            self.get_logger().warning(
                f'{device}: tcp_pose is in frame {frame_id!r}, expected '
                f'{topics.WORLD_FRAME!r}', throttle_duration_sec=5.0)
            self._put(_Reject(device, stamp_ns, WRONG_FRAME))
            return
        self._joined(device, self._devices[device].join.add_pose(stamp_ns, pose))

    def _on_tracking(self, device: str, msg: DiagnosticStatus) -> None:
        try:
            state, features, stamp_ns = tracking_of(msg)
        except ValueError as exc:
            self.get_logger().warning(f'{device}: unusable tracking status ({exc})',
                                      throttle_duration_sec=5.0)
            return
        self._joined(device, self._devices[device].join.add_tracking(stamp_ns, state,
                                                                     features))

    def _on_gripper(self, device: str, msg: JointState) -> None:
        try:
            width, stamp_ns = gripper_of(msg)
        except ValueError as exc:
            self.get_logger().warning(f'{device}: unusable gripper state ({exc})',
                                      throttle_duration_sec=5.0)
            return
        self._joined(device, self._devices[device].join.add_gripper(stamp_ns, width))

    def _joined(self, device: str, frame: TimedFrame | None) -> None:
        """Queue a joined frame, and a verdict for every frame the join gave up."""
        for stamp_ns in self._devices[device].join.take_dropped():
            self._put(_Reject(device, stamp_ns, INCOMPLETE))
        if frame is not None:
            self._put(_Frame(device, frame.tcp_pose, frame.stamp_ns, frame.tracking,
                             frame.features, frame.gripper_width))

    def _on_robot_base(self, device: str, msg: PoseStamped) -> None:
        try:
            pose, _, frame_id = pose_of(msg)
        except ValueError as exc:
            self.get_logger().error(f'{device}: unusable robot_base, keeping the old one ({exc})')
            return
        if frame_id != topics.WORLD_FRAME:
            self.get_logger().error(
                f'{device}: robot_base is in frame {frame_id!r}, expected '
                f'{topics.WORLD_FRAME!r}; keeping the old one')
            return
        self._put(_Base(device, pose))

    def _put(self, job: _Frame | _Base | _Reject) -> None:
        if isinstance(job, _Base):
            self._queue.put(job, timeout=1.0)  # rare and must not be lost: wait for room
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
                    self.get_logger().info(f'{job.device}: robot base placed')
                    continue
                self._publish(self._verdict(job))
            except Exception as exc:  # the worker must survive any one bad frame
                self.get_logger().error(f'{job.device}: check failed: {exc!r}')

    def _verdict(self, job: _Frame | _Reject) -> Verdict:
        entry = self._devices[job.device]
        with entry.lock:
            if isinstance(job, _Reject):
                return entry.validator.reject(job.stamp_ns, job.reason)
            return entry.validator.check(job.pose, job.stamp_ns, job.state, job.features,
                                         job.gripper_width)

    def _publish(self, verdict: Verdict) -> None:
        entry = self._devices[verdict.device]
        entry.validity_pub.publish(verdicts_to_array([verdict], verdict.stamp_ns))
        if verdict.joints is not None:
            entry.joints_pub.publish(
                joints_to_msg(self.model.joint_names, verdict.joints, verdict.stamp_ns))

    def destroy_node(self) -> None:
        """Stop the worker (it finishes the frames already queued), then the node."""
        self._queue.put(None)
        self._worker.join(timeout=5.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the validator node; a configuration it cannot use exits with status 2."""
    from nodes.runner import run_node

    try:
        run_node(ValidatorNode, args)
    except (ValueError, FileNotFoundError) as exc:  # KinematicsError, config errors
        print(f'validator: {exc}', file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == '__main__':
    main()
