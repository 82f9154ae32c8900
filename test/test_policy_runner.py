"""The policy runner: chunk planning and safety rules in the core, and the node over real DDS
(in-process) against a published arm state, every safety stop with its reason on the
DiagnosticArray."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import spinning, wait_until
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path as PathMsg
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from robot_helpers import constant_checkpoint
from sensor_msgs.msg import CompressedImage, JointState
from std_msgs.msg import Bool, UInt8MultiArray
from trajectory_msgs.msg import JointTrajectory

from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.kinematics import RobotModel
from robopocket_ros.msg_adapters.extras import extras_to_msg
from robopocket_ros.msg_adapters.gripper import joints_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg
from robopocket_ros.msg_adapters.model import checkpoint_to_msg
from robopocket_ros.msg_adapters.robot import events_from_array, joint_trajectory_from_msg
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_PUB
from robopocket_ros.nodes.kit.robot_description import robot_description, validator_config
from robopocket_ros.nodes.policy_runner import PolicyRunnerNode
from robopocket_ros.robot import (
    CAMERA_STALE,
    ENABLE_STALE,
    IK_FAILED,
    IK_JUMP,
    INPUTS_MISSING,
    JOINT_LIMIT,
    JOINT_VELOCITY,
    JOINTS_STALE,
    NOT_ENABLED,
    SINGULARITY,
    TCP_SPEED,
    WORKSPACE,
    ChunkPlan,
    Deadman,
    Refusal,
    SafetyConfig,
    SimArm,
    WorkspaceConfig,
    plan_chunk,
    stale_inputs,
)
from robopocket_ros.robot.runner import RunnerEvent
from robopocket_ros.sim import SIM_STATE_EXTRA, Renderer, encode_sim_state
from robopocket_ros.wire.topics import GRIPPER_JOINT

DT = 0.1


@pytest.fixture(scope='module')
def robot() -> tuple[RobotModel, Any]:
    return robot_description('')


@pytest.fixture(scope='module')
def start(robot: tuple[RobotModel, Any]) -> SimArm:
    model, config = robot
    arm = SimArm(model, config.feasibility.seed)
    arm.reset(1_000_000, 0)
    return arm


def _line(model: RobotModel, q0: np.ndarray, step: tuple[float, float, float], n: int = 8
          ) -> np.ndarray:
    """n TCP poses (base frame), each ``step`` (m, base axes) after the previous one."""
    poses = np.repeat(model.fk(q0)[None], n, axis=0)
    poses[:, :3, 3] += np.outer(np.arange(1, n + 1), step)
    return poses


# -- the core: planning and the gates -------------------------------------------------------

def test_a_feasible_chunk_becomes_joint_waypoints_that_reach_it(
        robot: tuple[RobotModel, Any], start: SimArm) -> None:
    model, config = robot
    poses = _line(model, start.joints, (0.01, 0.0, -0.01))
    plan = plan_chunk(model, config.feasibility.ik, SafetyConfig(), start.joints, poses,
                      np.full(8, 0.04), DT)
    assert isinstance(plan, ChunkPlan)
    assert plan.joints.shape == (8, model.nq)
    np.testing.assert_allclose(plan.times_s, DT * np.arange(1, 9))
    for q, pose in zip(plan.joints, poses, strict=True):
        np.testing.assert_allclose(model.fk(q)[:3, 3], pose[:3, 3], atol=2e-3)
    np.testing.assert_allclose(plan.widths, 0.04)


@pytest.mark.parametrize(('safety', 'step', 'reason'), [
    (SafetyConfig(workspace=WorkspaceConfig(box_max=(1.1, 0.55, 0.1))), (0, 0, 0.01),
     WORKSPACE),
    (SafetyConfig(workspace=WorkspaceConfig(shape='sphere', center=(0.6, 0.0, 0.2),
                                            radius=0.02)), (0.01, 0, 0), WORKSPACE),
    (SafetyConfig(max_tcp_speed=0.2), (0.03, 0, 0), TCP_SPEED),
    (SafetyConfig(), (0.0, 0.0, 0.0), None),
    (SafetyConfig(position_tolerance=1e-7, ik_iterations=1), (0.01, 0, 0), IK_FAILED),
    (SafetyConfig(joint_limit_margin=3.0), (0.01, 0, 0), JOINT_LIMIT),
    (SafetyConfig(singularity_error=1.0), (0.01, 0, 0), SINGULARITY),
    (SafetyConfig(max_joint_step=1e-4), (0.01, 0, 0), IK_JUMP),
    (SafetyConfig(velocity_scale=0.01), (0.01, 0, 0), JOINT_VELOCITY),
])
def test_each_rule_refuses_the_whole_chunk_with_its_reason(
        robot: tuple[RobotModel, Any], start: SimArm, safety: SafetyConfig,
        step: tuple[float, float, float], reason: str | None) -> None:
    model, config = robot
    plan = plan_chunk(model, config.feasibility.ik, safety, start.joints,
                      _line(model, start.joints, step), np.zeros(8), DT)
    if reason is None:
        assert isinstance(plan, ChunkPlan)
    else:
        assert isinstance(plan, Refusal) and plan.reason == reason, plan
        assert plan.detail


def test_an_unreachable_waypoint_is_an_ik_failure_not_a_clamped_pose(
        robot: tuple[RobotModel, Any], start: SimArm) -> None:
    model, config = robot
    far = np.repeat(model.fk(start.joints)[None], 2, axis=0)
    far[1, :3, 3] = (1.05, 0.0, 0.2)         # inside the box, beyond the arm's reach
    safety = SafetyConfig(max_tcp_speed=10.0)
    plan = plan_chunk(model, config.feasibility.ik, safety, start.joints, far, np.zeros(2), 1.0)
    assert isinstance(plan, Refusal) and plan.reason == IK_FAILED and plan.waypoint == 1


def test_a_later_waypoint_refuses_the_whole_chunk(robot: tuple[RobotModel, Any],
                                                  start: SimArm) -> None:
    model, config = robot
    poses = _line(model, start.joints, (0.0, 0.0, 0.0))
    poses[5, :3, 3] += (0.0, 0.0, 0.2)          # one waypoint jumps 20 cm up
    plan = plan_chunk(model, config.feasibility.ik, SafetyConfig(), start.joints, poses,
                      np.zeros(8), DT)
    assert isinstance(plan, Refusal) and plan.reason == TCP_SPEED and plan.waypoint == 5


def test_the_deadman_needs_a_fresh_true_and_false_stops_at_once() -> None:
    deadman = Deadman(0.5)
    assert deadman.hold_reason(0.0) == NOT_ENABLED
    deadman.update(True, 10.0)
    assert deadman.hold_reason(10.4) is None
    assert deadman.hold_reason(10.6) == ENABLE_STALE
    deadman.update(True, 11.0)
    deadman.update(False, 11.1)
    assert deadman.hold_reason(11.1) == NOT_ENABLED


def test_stale_inputs_names_what_is_old() -> None:
    cfg = SafetyConfig(max_joint_age_s=0.1, max_camera_age_s=0.2)
    s = 1_000_000_000
    assert stale_inputs(10 * s, 10 * s, 10 * s, True, cfg) is None
    assert stale_inputs(10 * s, 10 * s - s // 5, 10 * s, True, cfg) == JOINTS_STALE
    assert stale_inputs(10 * s, None, 10 * s, True, cfg) == JOINTS_STALE
    assert stale_inputs(10 * s, 10 * s, 10 * s - s // 2, True, cfg) == CAMERA_STALE
    assert stale_inputs(10 * s, 10 * s, None, False, cfg) is None


def test_the_robot_description_is_the_validators_file(tmp_path: Path) -> None:
    params = tmp_path / 'validator.yaml'
    params.write_text('validator:\n  ros__parameters:\n    tip_offset: [0, 0, 0.05, 0, 0, 0, 1]\n'
                      '    feasibility:\n      ik:\n        damping: 0.002\n')
    config = validator_config(str(params))
    assert config.tip_offset == [0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 1.0]
    assert config.feasibility.ik.damping == 0.002
    default, _ = robot_description('')
    longer, _ = robot_description(str(params))
    q = np.zeros(default.nq)
    np.testing.assert_allclose(
        np.linalg.norm(longer.fk(q)[:3, 3] - default.fk(q)[:3, 3]), 0.05, atol=1e-9)


# -- the node over DDS ----------------------------------------------------------------------

class ArmTopics:
    """Publishes an arm's state (joints + gripper, sim extras, optionally images) at 20 Hz,
    holds the enable if told to, and records what the runner sends."""

    def __init__(self, context: Context, arm: SimArm, images: bool = False) -> None:
        self.node = Node('arm_topics', context=context)
        self.arm = arm
        self.renderer = Renderer() if images else None
        self.jpeg = None
        n = self.node
        self.joints_pub = n.create_publisher(JointState, '/joint_states', STREAM_PUB)
        self.extras_pub = n.create_publisher(JointState, '/wrist/extras/sim_state', STREAM_PUB)
        self.image_pub = n.create_publisher(CompressedImage, '/wrist/camera/image/compressed',
                                            STREAM_PUB)
        self.enable_pub = n.create_publisher(Bool, '/policy_runner/enable', 10)
        self.ckpt_pub = n.create_publisher(UInt8MultiArray, '/model/checkpoint', LATCHED)
        self.events: list[RunnerEvent] = []
        self.commands: list[JointTrajectory] = []
        self.gripper: list[JointTrajectory] = []
        self.paths: list[PathMsg] = []
        self._lock = threading.Lock()
        n.create_subscription(DiagnosticArray, '/policy_runner/diagnostics', self._on_diag,
                              EVENTS)
        n.create_subscription(JointTrajectory, '/joint_trajectory_controller/joint_trajectory',
                              self.commands.append, 10)
        n.create_subscription(JointTrajectory, '/gripper_controller/joint_trajectory',
                              self.gripper.append, 10)
        n.create_subscription(PathMsg, '/policy_runner/plan/path', self.paths.append, EVENTS)
        self.joints = self.images = True
        self.enable = False
        n.create_timer(0.05, self._tick)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self._lock:
            self.events.extend(events_from_array(msg))

    def _tick(self) -> None:
        stamp = int(self.node.get_clock().now().nanoseconds)
        scene = self.arm.state
        if self.enable:
            self.enable_pub.publish(Bool(data=True))
        if self.joints:
            names = [*self.arm.model.joint_names, GRIPPER_JOINT]
            self.joints_pub.publish(joints_to_msg(names, [*self.arm.joints, scene.width], stamp))
            self.extras_pub.publish(extras_to_msg(encode_sim_state(scene), stamp,
                                                  SIM_STATE_EXTRA))
        if self.renderer is not None and self.images:
            if self.jpeg is None:
                self.jpeg = encode_jpeg(self.renderer.render(scene))
            self.image_pub.publish(compressed_to_msg(self.jpeg, stamp, 'wrist/camera_optical'))

    def reasons(self, kind: str) -> list[str]:
        with self._lock:
            return [e.reason for e in self.events if e.kind == kind]

    def sent(self) -> list[RunnerEvent]:
        with self._lock:
            return [e for e in self.events if e.kind == 'sent']


@pytest.fixture(scope='module')
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp('runner')
    return {'down': constant_checkpoint(root / 'down.ckpt'),
            'image': constant_checkpoint(root / 'image.ckpt', image_size=32),
            'v2': constant_checkpoint(root / 'v2.ckpt', step=(0.0, 0.0, -0.02),
                                      version='constant-2')}


@pytest.fixture
def rig(ros_context: Context, start: SimArm) -> Iterator[Any]:
    """Start a runner with ``(checkpoint, overrides)``; yields the arm topics."""
    nodes: list[Node] = []

    def make(checkpoint: Path, images: bool = False, **overrides: Any) -> tuple[ArmTopics,
                                                                              PolicyRunnerNode]:
        arm = ArmTopics(ros_context, start, images)
        params = [Parameter('checkpoint', value=str(checkpoint)),
                  Parameter('device', value='cpu')]
        params += [Parameter(k.replace('__', '.'), value=v) for k, v in overrides.items()]
        runner = PolicyRunnerNode(context=ros_context, parameter_overrides=params)
        nodes.extend([arm.node, runner])
        return arm, runner

    yield make
    for node in nodes:
        node.destroy_node()


def test_a_sent_chunk_is_a_joint_trajectory_for_the_controller_and_a_plan(
        rig: Any, executor: Executor, checkpoints: dict[str, Path], start: SimArm) -> None:
    arm, runner = rig(checkpoints['down'])
    arm.enable = True
    with spinning(executor, arm.node, runner):
        wait_until(lambda: arm.commands and arm.gripper and arm.paths, 20.0, 'a chunk')
    command = joint_trajectory_from_msg(arm.commands[0])
    assert command.joint_names == runner.model.joint_names and command.start_ns == 0
    np.testing.assert_allclose(command.times_s, DT * np.arange(1, 9), atol=1e-9)
    tcp = runner.model.fk(start.joints)
    reached = runner.model.fk(command.positions[0])
    # the constant policy: 1 cm back along the TCP's approach axis (up), then stay
    np.testing.assert_allclose(reached[:3, 3], tcp[:3, 3] - 0.01 * tcp[:3, 2], atol=2e-3)
    np.testing.assert_allclose(command.positions[-1], command.positions[0], atol=1e-3)
    grip = joint_trajectory_from_msg(arm.gripper[0])
    assert grip.joint_names == (GRIPPER_JOINT,)
    np.testing.assert_allclose(grip.positions[:, 0], 0.085)
    assert arm.paths[0].header.frame_id == runner.base_frame and len(arm.paths[0].poses) == 8
    sent = arm.sent()[0]
    assert sent.values['model_version'] == 'constant-1'
    assert float(sent.values['latency_ms']) >= float(sent.values['model_ms']) > 0


def test_no_motion_without_an_enable(rig: Any, executor: Executor,
                                     checkpoints: dict[str, Path]) -> None:
    arm, runner = rig(checkpoints['down'])
    with spinning(executor, arm.node, runner):
        wait_until(lambda: NOT_ENABLED in arm.reasons('hold'), 20.0, 'a not_enabled hold')
        time.sleep(1.0)                 # frames keep coming; the runner keeps holding
    assert arm.commands == [] and arm.sent() == []


def test_an_enable_that_goes_stale_stops_the_chunk_and_holds(
        rig: Any, executor: Executor, checkpoints: dict[str, Path]) -> None:
    arm, runner = rig(checkpoints['down'], safety__enable_timeout_s=0.3)
    with spinning(executor, arm.node, runner):
        wait_until(lambda: NOT_ENABLED in arm.reasons('hold'), 20.0, 'the model')
        arm.enable_pub.publish(Bool(data=True))      # one press, never repeated
        wait_until(lambda: ENABLE_STALE in arm.reasons('stop'), 10.0, 'a stop')
        wait_until(lambda: len(arm.commands) >= 2, 5.0, 'the stop command')
    assert len(arm.sent()) == 1
    assert joint_trajectory_from_msg(arm.commands[-1]).is_stop


def test_the_stop_command_interrupts_the_chunk_being_executed(
        rig: Any, executor: Executor, checkpoints: dict[str, Path]) -> None:
    arm, runner = rig(checkpoints['down'])
    arm.enable = True
    with spinning(executor, arm.node, runner):
        wait_until(lambda: arm.sent(), 20.0, 'a chunk')
        arm.enable = False
        arm.enable_pub.publish(Bool(data=False))
        wait_until(lambda: 'stopped' in arm.reasons('stop'), 5.0, 'the stop')
        wait_until(lambda: joint_trajectory_from_msg(arm.commands[-1]).is_stop
                   and joint_trajectory_from_msg(arm.gripper[-1]).is_stop, 5.0, 'stop commands')


def test_stale_joints_stop_the_chunk_and_hold(rig: Any, executor: Executor,
                                              checkpoints: dict[str, Path]) -> None:
    arm, runner = rig(checkpoints['down'], safety__max_joint_age_s=0.15)
    arm.enable = True
    with spinning(executor, arm.node, runner):
        wait_until(lambda: arm.sent(), 20.0, 'a chunk')
        arm.joints = False
        wait_until(lambda: JOINTS_STALE in arm.reasons('stop'), 5.0, 'a joints_stale stop')
    assert joint_trajectory_from_msg(arm.commands[-1]).is_stop


def test_a_stale_camera_stops_an_image_policy(rig: Any, executor: Executor,
                                              checkpoints: dict[str, Path]) -> None:
    arm, runner = rig(checkpoints['image'], images=True, safety__max_camera_age_s=0.15)
    arm.enable = True
    with spinning(executor, arm.node, runner):
        wait_until(lambda: arm.sent(), 20.0, 'a chunk')
        arm.images = False
        wait_until(lambda: CAMERA_STALE in arm.reasons('stop'), 5.0, 'a camera_stale stop')
    assert joint_trajectory_from_msg(arm.commands[-1]).is_stop


@pytest.mark.parametrize(('overrides', 'reason'), [
    ({'safety__workspace__box_max': [1.1, 0.55, 0.05]}, WORKSPACE),
    ({'safety__max_tcp_speed': 0.05}, TCP_SPEED),
    ({'safety__position_tolerance': 1e-7, 'safety__ik_iterations': 1}, IK_FAILED),
    ({'safety__joint_limit_margin': 3.0}, JOINT_LIMIT),
    ({'safety__singularity_error': 1.0}, SINGULARITY),
    ({'safety__max_joint_step': 1e-4}, IK_JUMP),
    ({'safety__velocity_scale': 0.005}, JOINT_VELOCITY),
])
def test_a_refused_chunk_is_not_sent_and_says_why(rig: Any, executor: Executor,
                                                  checkpoints: dict[str, Path],
                                                  overrides: dict[str, Any], reason: str) -> None:
    arm, runner = rig(checkpoints['down'], retry_s=0.2, **overrides)
    arm.enable = True
    with spinning(executor, arm.node, runner):
        wait_until(lambda: len(arm.reasons('refused')) >= 2, 20.0, f'{reason} refusals')
    assert set(arm.reasons('refused')) == {reason}
    assert arm.commands == [] and arm.sent() == []
    refusal = next(e for e in arm.events if e.kind == 'refused')
    assert refusal.detail and refusal.values['model_version'] == 'constant-1'


@pytest.mark.parametrize(('pin', 'expected'), [('', 'constant-2'),
                                               ('constant-1', 'constant-1')])
def test_new_weights_apply_between_chunks_unless_a_version_is_pinned(
        rig: Any, executor: Executor, checkpoints: dict[str, Path], pin: str,
        expected: str) -> None:
    arm, runner = rig(checkpoints['down'], pin_version=pin)
    arm.enable = True
    with spinning(executor, arm.node, runner):
        wait_until(lambda: arm.sent(), 20.0, 'a chunk')
        arm.ckpt_pub.publish(checkpoint_to_msg(checkpoints['v2'].read_bytes()))
        wait_until(lambda: len(arm.sent()) >= 4, 20.0, 'more chunks')
    versions = [e.values['model_version'] for e in arm.sent()]
    assert versions[0] == 'constant-1' and versions[-1] == expected


def test_an_input_that_never_arrives_holds_and_says_which(
        rig: Any, executor: Executor, checkpoints: dict[str, Path]) -> None:
    arm, runner = rig(checkpoints['down'], gripper__joint='left_finger_joint')
    arm.enable = True
    with spinning(executor, arm.node, runner):
        wait_until(lambda: INPUTS_MISSING in arm.reasons('hold'), 20.0, 'an inputs_missing hold')
    hold = next(e for e in arm.events if e.reason == INPUTS_MISSING)
    assert 'gripper' in hold.detail and arm.commands == []
