"""Simulated arm node: the block-sorting world as a ROS 2 arm (docs/robot.md, *sim_robot*).

It executes JointTrajectory commands for the arm and the gripper joint kinematically, as
ros2_control's joint_trajectory_controller interpolates them (``robopocket_ros.robot``),
and publishes at every 10 Hz control step ``/joint_states`` (arm joints + gripper, or the
gripper on ``topics.gripper_state`` where that is another topic),
the wrist camera (rendered fisheye JPEG, CameraInfo latched) and the simulation-only extras
streams of ``extras`` (``<extras_prefix>sim_state``, ``<extras_prefix>perceived_state``), all
with one stamp. Each episode is scored with the paper's
scoring and announced on ``episode_topic``; after ``episodes`` episodes the results go to
``results_path`` and the arm stops.

``mode: realtime`` steps on the wall clock. ``mode: lockstep`` (evaluation) keeps its own
clock and publishes it on ``/clock`` (run the policy runner with ``use_sim_time``): time
advances while a trajectory runs and otherwise stands still until a command arrives or
``idle_advance_s`` of wall time passes (then the arm holds for one step; before the first
command only the clock moves, so a runner still starting up costs the episode no steps).
The model's computing time thus costs no simulated time, as in the in-process evaluation.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Any, Literal

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, CompressedImage, JointState
from std_msgs.msg import Bool, String
from trajectory_msgs.msg import JointTrajectory

from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.msg_adapters.camera import camera_info_to_msg
from robopocket_ros.msg_adapters.events import json_to_msg
from robopocket_ros.msg_adapters.extras import extras_to_msg
from robopocket_ros.msg_adapters.gripper import joints_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg
from robopocket_ros.msg_adapters.robot import events_from_array, joint_trajectory_from_msg
from robopocket_ros.msg_adapters.time import to_time_msg
from robopocket_ros.nodes.kit.parameters import declare_config
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_PUB
from robopocket_ros.nodes.kit.robot_description import robot_description
from robopocket_ros.nodes.kit.runner import run_node
from robopocket_ros.robot import SimArm
from robopocket_ros.robot.follower import TrajectoryFollower
from robopocket_ros.robot.topics import RobotTopics
from robopocket_ros.sim import (
    CONTROL_DT,
    DEFAULT_CAMERA,
    DIFFICULTIES,
    SIM_EXTRAS,
    SIM_STATE_EXTRA,
    DifficultyName,
    EpisodeScore,
    Renderer,
    SimConfig,
    SimError,
    SimSensors,
)
from robopocket_ros.util.atomic import write_atomic
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire.topics import GRIPPER_JOINT

NODE_NAME = 'sim_robot'
CAMERA_FRAME = 'wrist/camera_optical'
SETTLE_S = 0.05
"""Lockstep: after an arm command, wait this long (wall) for its gripper command."""
STEP_NS = round(CONTROL_DT * 1e9)


@dataclass
class SimRobotConfig:
    """Parameters of the simulated arm (defaults also in config/sim_robot.yaml)."""

    robot_params: str = setting('', "the validator's parameter file holding the robot "
                                "description; '' = config/validator.yaml")
    mode: Literal['realtime', 'lockstep'] = setting(
        'realtime', 'realtime (wall clock) or lockstep (own /clock, see docs/robot.md)')
    idle_advance_s: float = setting(
        0.5, 'lockstep: wall seconds without a trajectory before the arm holds one step',
        range=(0.01, 60.0))
    first_seed: int = setting(1_000_000, 'layout seed of the first episode (then +1, ...)',
                              range=(0, 2**31 - 1))
    episodes: int = setting(0, 'episodes to run, then stop; 0: keep going',
                            range=(0, 1_000_000))
    max_steps: int = setting(400, 'control steps (10 Hz) before an episode is cut off',
                             range=(1, 100_000))
    difficulty: DifficultyName = setting('normal', 'layout preset: easy, normal or hard')
    results_path: str = setting('', 'write the scores here (JSON) after the last episode')
    publish_images: bool = setting(True, 'render and publish the wrist camera')
    extras: list[str] = setting([SIM_STATE_EXTRA], 'SIMULATION ONLY extras streams published '
                                'each step on <extras_prefix><name>: sim_state, perceived_state, '
                                'object_map, map_relations')
    jpeg_quality: int = setting(85, 'JPEG quality of the camera images', range=(1, 100))
    hold_enable: bool = setting(False, 'act as the operator holding the enable: publish '
                                'true on topics.enable while episodes run')
    episode_topic: str = setting('/sim_robot/episode', 'std_msgs/String JSON score of each '
                                 'finished episode')
    runner_diagnostics: str = setting(
        '', "lockstep: the policy runner's diagnostics topic; a refused chunk or a hold there "
        "makes the arm hold a step at once instead of after idle_advance_s ('' = off)")
    topics: RobotTopics = field(default_factory=RobotTopics)

    def __post_init__(self) -> None:
        if len(set(self.extras)) != len(self.extras) or not set(self.extras) <= set(SIM_EXTRAS):
            raise SimError(f'extras must be distinct names of {list(SIM_EXTRAS)}, got '
                           f'{list(self.extras)}')


class SimRobotNode(Node):
    """The simulated world as a ROS arm (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.config = cfg = declare_config(self, SimRobotConfig)
        model, robot = robot_description(cfg.robot_params)
        self.arm = SimArm(model, robot.feasibility.seed,
                          SimConfig(difficulty=DIFFICULTIES[cfg.difficulty]), cfg.max_steps)
        self.renderer = Renderer(geometry=self.arm.config.geometry) if cfg.publish_images else None
        self.lockstep = cfg.mode == 'lockstep'
        self.scores: list[EpisodeScore] = []
        self.commands = 0
        self.finished = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._sim_ns = time.time_ns() // STEP_NS * STEP_NS
        self._last_advance_s = time.monotonic()
        self._arm_command_s: float | None = None
        self._commanded = False
        t = cfg.topics
        self.joints_pub = self.create_publisher(JointState, t.joint_states, STREAM_PUB)
        self.gripper_pub = (self.create_publisher(JointState, t.gripper_state, STREAM_PUB)
                            if t.gripper_state and t.gripper_state != t.joint_states else None)
        """The gripper joint on its own topic, where one is configured."""
        self.image_pub = self.create_publisher(CompressedImage, t.image, STREAM_PUB)
        self.extras_pubs = {name: self.create_publisher(
            JointState, f'{t.extras_prefix}{name}', STREAM_PUB) for name in cfg.extras}
        self.episode_pub = self.create_publisher(String, cfg.episode_topic, EVENTS)
        self.clock_pub = self.create_publisher(ClockMsg, '/clock', 10) if self.lockstep else None
        info = self.create_publisher(CameraInfo, t.camera_info, LATCHED)
        info.publish(camera_info_to_msg(DEFAULT_CAMERA, self._sim_ns, CAMERA_FRAME))
        self.enable_pub = self.create_publisher(Bool, t.enable, 10) if cfg.hold_enable else None
        self.create_subscription(JointTrajectory, t.command,
                                 lambda m: self._on_command(self.arm.arm, m), 10)
        if t.gripper_command:
            self.create_subscription(JointTrajectory, t.gripper_command,
                                     lambda m: self._on_command(self.arm.gripper, m), 10)
        self._advance_now = False
        if cfg.runner_diagnostics:
            self.create_subscription(DiagnosticArray, cfg.runner_diagnostics,
                                     self._on_runner, EVENTS)
        self.arm.reset(cfg.first_seed, self._sim_ns)
        self.sensors = SimSensors(cfg.extras, cfg.first_seed)
        if self.lockstep:
            self.create_timer(0.002, self._lockstep_tick, clock=self._steady)
        else:
            self.create_timer(CONTROL_DT, self._realtime_tick, clock=self._steady)
        if self.enable_pub is not None:
            self.create_timer(0.05, self._hold_enable, clock=self._steady)
        self._publish()
        self.get_logger().info(
            f'simulated {model.urdf_path.name} ({model.nq} joints), {cfg.mode}, episodes from '
            f'seed {cfg.first_seed}; commands on {t.command}')

    def _on_command(self, follower: TrajectoryFollower, msg: JointTrajectory) -> None:
        try:
            command = joint_trajectory_from_msg(msg)
            follower.command(command, self._now_ns())
        except RobopocketError as exc:
            self.get_logger().error(f'trajectory refused: {exc}')
            return
        self.commands += follower is self.arm.arm
        self._commanded = True
        if follower is self.arm.arm:
            self._arm_command_s = time.monotonic()

    def _on_runner(self, msg: DiagnosticArray) -> None:
        try:
            events = events_from_array(msg)
        except RobopocketError as exc:
            self.get_logger().warning(f'runner diagnostics ignored: {exc}',
                                      throttle_duration_sec=5.0)
            return
        if any(e.kind in ('refused', 'hold') for e in events):
            self._advance_now = True

    def _now_ns(self) -> int:
        return self._sim_ns if self.lockstep else time.time_ns()

    def _hold_enable(self) -> None:
        if self.enable_pub is not None and not self.finished:
            self.enable_pub.publish(Bool(data=True))

    def _realtime_tick(self) -> None:
        if not self.finished:
            self._step(time.time_ns())

    def _lockstep_tick(self) -> None:
        if self.finished:
            return
        now = time.monotonic()
        arm, gripper = self.arm.arm, self.arm.gripper
        running = arm.end_ns > self._sim_ns
        settled = (gripper.end_ns > self._sim_ns or self._arm_command_s is None
                   or now - self._arm_command_s >= SETTLE_S)
        idle = self._advance_now or now - self._last_advance_s >= self.config.idle_advance_s
        if running:
            if settled:
                self._step(self._sim_ns + STEP_NS)
        elif idle and self._commanded:
            self._step(self._sim_ns + STEP_NS)        # no trajectory: the arm holds a step
        elif idle:      # before the first command: time passes, the world waits for it
            self._sim_ns += STEP_NS
            self._last_advance_s = now
            self._advance_now = False
            self._publish()

    def _step(self, now_ns: int) -> None:
        self._sim_ns = now_ns
        self._last_advance_s = time.monotonic()
        self._advance_now = False
        self.arm.step(now_ns)
        if self.arm.done:
            self._end_episode()
        if not self.finished:
            self._publish()

    def _end_episode(self) -> None:
        score = self.arm.score()
        self.scores.append(score)
        self.episode_pub.publish(json_to_msg({
            'episode': len(self.scores) - 1, 'seed': self.arm.seed, 'points': score.points,
            'normalized': round(score.normalized, 4), 'steps': score.steps,
            'block_points': list(score.block_points)}))
        self.get_logger().info(f'episode {len(self.scores) - 1} (seed {self.arm.seed}): '
                               f'{score.points} points in {score.steps} steps')
        if self.config.episodes and len(self.scores) >= self.config.episodes:
            self.finished = True
            if self.config.results_path:
                write_atomic(self.config.results_path, json.dumps(self.results()))
            return
        if self.lockstep:   # land after the trajectory the reset cancels
            self._sim_ns = max(self._sim_ns, self.arm.arm.end_ns, self.arm.gripper.end_ns)
        seed = self.config.first_seed + len(self.scores)
        self.arm.reset(seed, self._now_ns())
        self.sensors = SimSensors(self.config.extras, seed)

    def results(self) -> dict[str, Any]:
        """The scores so far (what ``results_path`` receives)."""
        return {'first_seed': self.config.first_seed, 'episodes': len(self.scores),
                'points': [s.points for s in self.scores],
                'block_points': [list(s.block_points) for s in self.scores],
                'sorted_order': [list(s.sorted_order) for s in self.scores],
                'steps': [s.steps for s in self.scores], 'commands': self.commands}

    def _publish(self) -> None:
        stamp = self._now_ns()
        scene = self.arm.state
        if self.renderer is not None:
            jpeg = encode_jpeg(self.renderer.render(scene), self.config.jpeg_quality)
            self.image_pub.publish(compressed_to_msg(jpeg, stamp, CAMERA_FRAME))
        for name, values in self.sensors.read(scene, stamp / 1e9).items():
            self.extras_pubs[name].publish(extras_to_msg(values, stamp, name))
        if self.gripper_pub is None:
            names = [*self.arm.model.joint_names, GRIPPER_JOINT]
            self.joints_pub.publish(joints_to_msg(names, [*self.arm.joints, scene.width],
                                                  stamp))
        else:
            self.joints_pub.publish(joints_to_msg(self.arm.model.joint_names,
                                                  list(self.arm.joints), stamp))
            self.gripper_pub.publish(joints_to_msg([GRIPPER_JOINT], [scene.width], stamp))
        if self.clock_pub is not None:    # after the state: a reader never sees it as old
            self.clock_pub.publish(ClockMsg(clock=to_time_msg(stamp)))


def main(args: list[str] | None = None) -> None:
    """Run the simulated arm."""
    run_node(SimRobotNode, args)


__all__ = ['SimRobotConfig', 'SimRobotNode', 'main']

if __name__ == '__main__':
    main()
