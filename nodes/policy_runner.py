"""Policy runner node: a policy checkpoint driving a ROS 2 arm (docs/robot.md).

Inputs: the wrist camera (CompressedImage), ``/joint_states`` (the arm joints and, by
default, the gripper joint) and the extras streams the policy observes. The TCP comes from
the FK of the measured joints with the validator's robot description; the observation from
the one observation builder (``robopocket_ros.domain.observation``). Each query's
``exec_horizon`` steps are solved (IK per waypoint, seeded from the measured joints),
checked (``robopocket_ros.robot.plan_chunk``) and sent as a JointTrajectory to the arm's
joint_trajectory_controller, the widths as a JointTrajectory of the gripper joint. Nothing
moves without a fresh enable; stale inputs hold and stop; a refused chunk is not sent.
Every decision is logged and published on ``diagnostics`` (DiagnosticArray); each sent plan
also as nav_msgs/Path and MarkerArray in the robot base frame.

The model runs on :class:`robopocket_ros.inference.InferenceServer`'s worker thread; new
weights from ``/model/checkpoint`` are swapped in between chunks (``pin_version`` keeps
one version).
"""

from __future__ import annotations

import functools
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.node import Node
from rclpy.subscription import Subscription
from sensor_msgs.msg import CompressedImage, JointState
from std_msgs.msg import Bool, UInt8MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.domain.trajectory import Trajectory
from robopocket_ros.inference import InferenceServer, ModelEvent, QueryRequest, QueryResult
from robopocket_ros.msg_adapters.model import checkpoint_from_msg
from robopocket_ros.msg_adapters.robot import (
    event_to_array,
    joint_trajectory_to_msg,
    stop_trajectory_msg,
)
from robopocket_ros.msg_adapters.trajectory import trajectory_to_markers, trajectory_to_path
from robopocket_ros.nodes.kit.parameters import declare_config
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_SUB
from robopocket_ros.nodes.kit.robot_description import robot_description
from robopocket_ros.nodes.kit.runner import run_node
from robopocket_ros.policy import Checkpoint, resolve_device
from robopocket_ros.robot import (
    BAD_PREDICTION,
    CAMERA_STALE,
    INPUTS_MISSING,
    JOINTS_STALE,
    NO_MODEL,
    Deadman,
    Refusal,
    SafetyConfig,
    plan_chunk,
    stale_inputs,
)
from robopocket_ros.robot.gripper import GripperMapping
from robopocket_ros.robot.runner import QueryClock, RunnerEvent, StampBuffer
from robopocket_ros.robot.topics import RobotTopics
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire import topics as wire
from robopocket_ros.wire.decode import extras_of, joints_of, jpeg_of
from robopocket_ros.wire.errors import WireError

NODE_NAME = 'policy_runner'
ARM = 'arm'
STOPPED = 'stopped'
"""Reason of a stop by the enable going false while a chunk runs."""


@dataclass
class PolicyRunnerConfig:
    """Parameters of the policy runner (defaults also in config/policy_runner.yaml)."""

    checkpoint: str = setting('', "checkpoint file run at start-up; '' waits for "
                              '/model/checkpoint')
    pin_version: str = setting('', "run only this model version; '' takes every new one "
                               'from /model/checkpoint between chunks')
    device: str = setting('auto', 'torch device: auto, cpu or cuda')
    torch_threads: int = setting(1, 'torch intra-op threads (0 = torch default)',
                                 range=(0, 256))
    robot_params: str = setting('', "the validator's parameter file holding the robot "
                                "description; '' = config/validator.yaml")
    time_scale: float = setting(
        1.0, 'execute each chunk this many times slower than the policy plans it (a first '
        'run: 2 to 4); the limits are checked on the slowed chunk', range=(1.0, 20.0))
    sync_tolerance_s: float = setting(
        0.05, 'the joints, gripper and extras of an observation must be this close to its '
        'anchor (the image, or the joints without one) (s)', range=(0.0, 1.0))
    retry_s: float = setting(0.5, 'after a refused chunk, query the same observation again '
                             'after this (s)', range=(0.01, 60.0))
    watchdog_period_s: float = setting(0.02, 'how often a running chunk is checked (s)',
                                       range=(0.001, 1.0))
    diagnostics_topic: str = setting('/policy_runner/diagnostics',
                                     'DiagnosticArray of every decision')
    plan_topic: str = setting('/policy_runner/plan', 'the sent plan: <topic>/path '
                              '(nav_msgs/Path), <topic>/markers (MarkerArray)')
    topics: RobotTopics = field(default_factory=RobotTopics)
    gripper: GripperMapping = field(default_factory=GripperMapping)
    safety: SafetyConfig = field(default_factory=SafetyConfig)


class PolicyRunnerNode(Node):
    """Runs a policy on the arm, chunk by chunk, inside the safety rules."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.config = cfg = declare_config(self, PolicyRunnerConfig)
        if cfg.torch_threads > 0:
            torch.set_num_threads(cfg.torch_threads)
        resolve_device(cfg.device)
        self.model, robot = robot_description(cfg.robot_params)
        self.ik = robot.feasibility.ik
        self.base_frame = robot.base_frame
        self.safety = cfg.safety
        self.lock = threading.Lock()
        self.deadman = Deadman(cfg.safety.enable_timeout_s)
        self.clock_state = QueryClock(retry_s=cfg.retry_s)
        self.joints: StampBuffer[npt.NDArray[np.float64]] = StampBuffer()
        self.widths: StampBuffer[float] = StampBuffer()
        self.images: StampBuffer[bytes] = StampBuffer(4)
        self.extras: dict[str, StampBuffer[npt.NDArray[np.float32]]] = {}
        self._extras_subs: dict[str, Subscription] = {}
        self._pending: dict[int, npt.NDArray[np.float64]] = {}
        self._next_query = 0
        self._last_hold = ''
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        t = cfg.topics
        self.command_pub = self.create_publisher(JointTrajectory, t.command, 10)
        self.gripper_pub = (self.create_publisher(JointTrajectory, t.gripper_command, 10)
                            if t.gripper_command else None)
        self.diag_pub = self.create_publisher(DiagnosticArray, cfg.diagnostics_topic, EVENTS)
        self.path_pub = self.create_publisher(Path, f'{cfg.plan_topic}/path', EVENTS)
        self.markers_pub = self.create_publisher(MarkerArray, f'{cfg.plan_topic}/markers',
                                                 EVENTS)
        self.create_subscription(JointState, t.joint_states, self._on_joints, STREAM_SUB)
        if t.gripper_state and t.gripper_state != t.joint_states:
            self.create_subscription(JointState, t.gripper_state, self._on_gripper, STREAM_SUB)
        self.create_subscription(CompressedImage, t.image, self._on_image, STREAM_SUB)
        self.create_subscription(Bool, t.enable, self._on_enable, 10)
        self.create_subscription(UInt8MultiArray, wire.MODEL_CHECKPOINT, self._on_checkpoint,
                                 LATCHED)
        self.server = InferenceServer(self._on_result, self._on_model, cfg.device, 1)
        self.server.start()
        if cfg.checkpoint:
            path = FsPath(cfg.checkpoint).expanduser()
            try:
                self.server.load(path.read_bytes(), str(path))
            except OSError as exc:
                self.get_logger().error(f'cannot read checkpoint {path}: {exc.strerror}; '
                                        f'waiting for {wire.MODEL_CHECKPOINT}')
        self.create_timer(cfg.watchdog_period_s, self._watchdog, clock=self._steady)
        self.get_logger().info(
            f'running {self.model.nq} joints {list(self.model.joint_names)} of '
            f'{self.model.urdf_path.name} ({self.base_frame} -> {robot.tip_frame}); '
            f'commands on {t.command}, enable on {t.enable}')

    # -- time ------------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _now_s(self) -> float:
        return time.monotonic()

    # -- inputs (executor thread) -----------------------------------------------------------
    def _warn(self, what: str, exc: Exception) -> None:
        self.get_logger().warning(f'{what} ignored: {exc}', throttle_duration_sec=5.0)

    def _on_joints(self, msg: JointState) -> None:
        try:
            names, positions, stamp = joints_of(msg)
        except WireError as exc:
            self._warn('joint state', exc)
            return
        index = {n: i for i, n in enumerate(names)}
        gripper = self.config.gripper.joint
        with self.lock:
            if all(n in index for n in self.model.joint_names):
                self.joints.add(stamp, positions[[index[n] for n in self.model.joint_names]])
            if gripper in index and self.config.topics.gripper_state == (
                    self.config.topics.joint_states):
                self.widths.add(stamp, self.config.gripper.to_width(positions[index[gripper]]))
            self._maybe_query()

    def _on_gripper(self, msg: JointState) -> None:
        try:
            names, positions, stamp = joints_of(msg)
        except WireError as exc:
            self._warn('gripper state', exc)
            return
        if self.config.gripper.joint in names:
            with self.lock:
                self.widths.add(stamp, self.config.gripper.to_width(
                    positions[names.index(self.config.gripper.joint)]))
                self._maybe_query()

    def _on_image(self, msg: CompressedImage) -> None:
        try:
            jpeg, stamp = jpeg_of(msg)
        except WireError as exc:
            self._warn('image', exc)
            return
        with self.lock:
            self.images.add(stamp, jpeg)
            self._maybe_query()

    def _on_extras(self, name: str, msg: JointState) -> None:
        try:
            values, stamp = extras_of(msg)
        except WireError as exc:
            self._warn(f'extras {name}', exc)
            return
        with self.lock:
            self.extras[name].add(stamp, values)
            self._maybe_query()

    def _subscribe_extras(self, names: tuple[str, ...]) -> None:
        for name in names:
            if name not in self._extras_subs:
                self.extras[name] = StampBuffer()
                self._extras_subs[name] = self.create_subscription(
                    JointState, f'{self.config.topics.extras_prefix}{name}',
                    functools.partial(self._on_extras, name), STREAM_SUB)

    def _on_enable(self, msg: Bool) -> None:
        with self.lock:
            self.deadman.update(bool(msg.data), self._now_s())
            if not msg.data and self.clock_state.executing(self._now_ns()):
                self._stop(STOPPED, 'enable went false')
            if msg.data:
                self._maybe_query()

    def _on_checkpoint(self, msg: UInt8MultiArray) -> None:
        try:
            data = checkpoint_from_msg(msg)
            if self.config.pin_version:
                version = Checkpoint.from_bytes(data).version
                if version != self.config.pin_version:
                    self.get_logger().info(f'ignoring model {version}: pinned to '
                                           f'{self.config.pin_version}')
                    return
        except RobopocketError as exc:
            self.get_logger().error(f'checkpoint message rejected: {exc}')
            return
        self.server.load(data, wire.MODEL_CHECKPOINT)

    # -- decisions (under the lock) ---------------------------------------------------------
    def _report(self, event: RunnerEvent) -> None:
        text = f'{event.kind} {event.reason}: {event.detail}' if event.reason else event.kind
        if event.kind == 'sent':
            self.get_logger().debug(text)
        elif event.kind == 'hold':
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        self.diag_pub.publish(event_to_array(event, self._now_ns(), self.base_frame))

    def _hold(self, reason: str, detail: str, stamp_ns: int) -> None:
        """Report a hold once per reason (a hold repeats at the input rate)."""
        if reason != self._last_hold:
            self._last_hold = reason
            self._report(RunnerEvent('hold', reason, detail, stamp_ns))

    def _stop(self, reason: str, detail: str) -> None:
        """Interrupt the chunk being executed: the controllers hold where they are."""
        self.command_pub.publish(stop_trajectory_msg(self.model.joint_names))
        if self.gripper_pub is not None:
            self.gripper_pub.publish(stop_trajectory_msg([self.config.gripper.joint]))
        self.clock_state.stopped()
        self._last_hold = reason
        self._report(RunnerEvent('stop', reason, detail))

    def _watchdog(self) -> None:
        with self.lock:
            now_ns = self._now_ns()
            if not self.clock_state.executing(now_ns):
                return
            cfg = self.server.config
            need_camera = cfg is not None and cfg.observation.image_size is not None
            reason = self.deadman.hold_reason(self._now_s()) or stale_inputs(
                now_ns, self.joints.newest_stamp, self.images.newest_stamp, need_camera,
                self.safety)
            if reason is not None:
                self._stop(reason, 'during a chunk')

    def _maybe_query(self) -> None:
        cfg = self.server.config
        if cfg is None:
            self._hold(NO_MODEL, 'no checkpoint loaded yet', 0)
            return
        if cfg.observation.extras and set(cfg.observation.extras) - set(self._extras_subs):
            self._subscribe_extras(tuple(cfg.observation.extras))
        need_image = cfg.observation.image_size is not None
        anchor = self.images.newest_stamp if need_image else self.joints.newest_stamp
        if anchor is None:
            self._hold(CAMERA_STALE if need_image else JOINTS_STALE,
                       f'no {"image" if need_image else "joint state"} yet', 0)
            return
        newest = {'joints': self.joints.newest_stamp, 'gripper': self.widths.newest_stamp}
        newest.update({f'extras {n}': self.extras[n].newest_stamp
                       for n in cfg.observation.extras})
        missing = [name for name, stamp in newest.items() if stamp is None]
        if missing:
            self._hold(INPUTS_MISSING, f'nothing received yet on {", ".join(missing)}', anchor)
            return
        if not self.clock_state.due(anchor, self._now_s()):
            return
        tol = round(self.config.sync_tolerance_s * 1e9)
        q = self.joints.nearest(anchor, tol)
        width = self.widths.nearest(anchor, tol)
        jpeg = self.images.nearest(anchor, 0) if need_image else None
        extras = {name: self.extras[name].nearest(anchor, tol) for name in cfg.observation.extras}
        if q is None or width is None or (need_image and jpeg is None) or any(
                v is None for v in extras.values()):
            return      # the rest of this observation is still on its way
        now_ns = self._now_ns()
        reason = self.deadman.hold_reason(self._now_s()) or stale_inputs(
            now_ns, self.joints.newest_stamp, self.images.newest_stamp, need_image, self.safety)
        if reason is not None:
            self._hold(reason, f'observation age {(now_ns - anchor) * 1e-9:.3f} s', anchor)
            return
        self._last_hold = ''
        frame = TimedFrame(stamp_ns=anchor, tcp_pose=self.model.fk(q), gripper_width=width,
                           jpeg=jpeg, extras={k: v for k, v in extras.items() if v is not None})
        query = self._next_query
        self._next_query += 1
        self._pending = {query: q}
        self.clock_state.queried(anchor)
        self.server.submit(QueryRequest(ARM, query, 'horizon', frame))

    # -- results (worker thread) ----------------------------------------------------------
    def _on_result(self, result: QueryResult) -> None:
        request = result.request
        with self.lock:
            q = self._pending.pop(request.query, None)
            if q is None:
                return
            stamp = request.frame.stamp_ns
            values: dict[str, float | str] = {
                'query': float(request.query), 'model_version': result.model_version or '',
                'model_ms': round(result.model_ms, 3)}
            if result.trajectory is None:
                self.clock_state.refused(self._now_s())
                self._report(RunnerEvent('refused', BAD_PREDICTION, result.error, stamp,
                                         values))
                return
            horizon = min(result.exec_horizon, len(result.trajectory))
            traj = result.trajectory
            plan = plan_chunk(self.model, self.ik, self.safety, q, traj.poses[:horizon],
                              traj.widths[:horizon], traj.dt * self.config.time_scale)
            if isinstance(plan, Refusal):
                self.clock_state.refused(self._now_s())
                values.update({'waypoint': float(plan.waypoint), **plan.metrics})
                self._report(RunnerEvent('refused', plan.reason, plan.detail, stamp, values))
                return
            reason = self.deadman.hold_reason(self._now_s())
            if reason is not None:
                self.clock_state.refused(self._now_s())
                self._hold(reason, 'the enable ended during the query', stamp)
                return
            self.command_pub.publish(joint_trajectory_to_msg(self.model.joint_names,
                                                             plan.joints, plan.times_s))
            if self.gripper_pub is not None:
                g = self.config.gripper
                self.gripper_pub.publish(joint_trajectory_to_msg(
                    [g.joint], [[g.to_position(float(w))] for w in plan.widths],
                    plan.times_s))
            now_ns = self._now_ns()
            self.clock_state.sent(max(now_ns, stamp), float(plan.times_s[-1]))
            values['latency_ms'] = round((now_ns - stamp) * 1e-6, 3)
            self._report(RunnerEvent('sent', '', f'{horizon} waypoints', stamp, values))
            dt = float(plan.times_s[0])
            shown = Trajectory(plan.tcp, plan.widths, dt, max(now_ns, stamp) + round(dt * 1e9),
                               self.base_frame)
            self.path_pub.publish(trajectory_to_path(shown, stamp_ns=stamp))
            self.markers_pub.publish(trajectory_to_markers(shown, f'{NODE_NAME}/plan', stamp))

    def _on_model(self, event: ModelEvent) -> None:
        if event.rejected is not None:
            self.get_logger().error(f'rejected checkpoint from {event.source}: '
                                    f'{event.rejected}; still running {event.version}')
        else:
            self.get_logger().info(f'now running model {event.version} (was {event.previous})')

    def destroy_node(self) -> None:
        """Stop the model threads, then the node."""
        self.server.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the policy runner."""
    run_node(PolicyRunnerNode, args)


__all__ = ['PolicyRunnerConfig', 'PolicyRunnerNode', 'main']

if __name__ == '__main__':
    main()
