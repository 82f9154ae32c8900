"""The simulated arm: the trajectory follower and the sim arm in the core, and the sim_robot
node over real DDS (in-process): what it publishes, how it executes commands, scoring."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import spinning, wait_until
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, CompressedImage, JointState
from std_msgs.msg import Bool, String
from trajectory_msgs.msg import JointTrajectory

from robopocket_ros.domain.observation import decode_jpeg
from robopocket_ros.geometry import relative
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.robot import (
    joint_trajectory_from_msg,
    joint_trajectory_to_msg,
    stop_trajectory_msg,
)
from robopocket_ros.msg_adapters.time import from_time_msg
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_SUB
from robopocket_ros.nodes.kit.robot_description import robot_description
from robopocket_ros.nodes.sim_robot import SimRobotNode
from robopocket_ros.robot import JointTrajectoryCommand, RobotError, SimArm, TrajectoryFollower
from robopocket_ros.sim import DEFAULT_CAMERA, SIM_STATE_DIM, World
from robopocket_ros.wire.decode import camera_of, extras_of, joints_of, jpeg_of
from robopocket_ros.wire.topics import GRIPPER_JOINT

S = 1_000_000_000


def _cmd(names: tuple[str, ...], times: list[float], positions: list[list[float]],
         start_ns: int = 0) -> JointTrajectoryCommand:
    return JointTrajectoryCommand(names, np.array(times), np.array(positions), start_ns)


# -- the core -------------------------------------------------------------------------------

def test_the_follower_interpolates_linearly_from_where_it_was_and_then_holds() -> None:
    f = TrajectoryFollower(('a', 'b'), [0.0, 1.0])
    f.command(_cmd(('b', 'a'), [0.5, 1.0], [[3.0, 1.0], [3.0, 2.0]]), 10 * S)
    np.testing.assert_allclose(f.sample(10 * S), [0.0, 1.0])
    np.testing.assert_allclose(f.sample(10 * S + S // 4), [0.5, 2.0])
    np.testing.assert_allclose(f.sample(10 * S + 3 * S // 4), [1.5, 3.0])
    np.testing.assert_allclose(f.sample(20 * S), [2.0, 3.0])
    assert f.end_ns == 11 * S


def test_a_new_trajectory_replaces_the_old_from_the_current_position() -> None:
    f = TrajectoryFollower(('a',), [0.0])
    f.command(_cmd(('a',), [1.0], [[1.0]]), 0)
    f.command(_cmd(('a',), [1.0], [[0.0]]), S // 2)
    np.testing.assert_allclose(f.sample(S // 2), [0.5])
    np.testing.assert_allclose(f.sample(S), [0.25])


def test_an_empty_trajectory_stops_where_the_joints_are() -> None:
    f = TrajectoryFollower(('a',), [0.0])
    f.command(_cmd(('a',), [1.0], [[1.0]]), 0)
    f.command(JointTrajectoryCommand(('a',), np.zeros(0), np.zeros((0, 1))), S // 4)
    np.testing.assert_allclose(f.sample(5 * S), [0.25])


def test_a_stamped_trajectory_waits_for_its_start() -> None:
    f = TrajectoryFollower(('a',), [0.0])
    f.command(_cmd(('a',), [1.0], [[1.0]], start_ns=2 * S), 0)
    np.testing.assert_allclose(f.sample(S), [0.0])
    np.testing.assert_allclose(f.sample(5 * S // 2), [0.5])


def test_bad_trajectories_are_refused() -> None:
    f = TrajectoryFollower(('a', 'b'), [0.0, 0.0])
    with pytest.raises(RobotError, match='this controller has'):
        f.command(_cmd(('a', 'c'), [1.0], [[1.0, 1.0]]), 0)
    with pytest.raises(RobotError, match='positive and increasing'):
        _cmd(('a',), [1.0, 0.5], [[1.0], [2.0]])
    with pytest.raises(RobotError, match='finite'):
        _cmd(('a',), [1.0], [[float('nan')]])


def test_the_sim_arm_starts_at_the_layout_and_moves_the_gripper_by_fk() -> None:
    model, config = robot_description('')
    arm = SimArm(model, config.feasibility.seed, max_steps=5)
    scene = arm.reset(7, 0)
    layout = World.from_seed(7).state.tcp
    np.testing.assert_allclose(scene.tcp, layout, atol=1e-3)
    np.testing.assert_allclose(arm.base @ model.fk(arm.joints), scene.tcp, atol=1e-9)
    target = arm.joints + 0.05
    arm.arm.command(_cmd(model.joint_names, [0.1], [list(target)]), 0)
    arm.gripper.command(_cmd((GRIPPER_JOINT,), [0.1], [[0.03]]), 0)
    scene = arm.step(S // 10)
    np.testing.assert_allclose(arm.joints, target)
    np.testing.assert_allclose(relative(arm.base, scene.tcp), model.fk(target), atol=1e-9)
    assert scene.closed and scene.width == pytest.approx(0.03)
    for k in range(2, 6):
        arm.step(k * S // 10)
    assert arm.done and arm.score().steps == 5


# -- the node -------------------------------------------------------------------------------

class Listener:
    """Records what the sim arm publishes and sends it commands."""

    def __init__(self, context: Context) -> None:
        self.node = n = Node('sim_listener', context=context)
        self.joints: list[JointState] = []
        self.images: list[CompressedImage] = []
        self.extras: list[JointState] = []
        self.infos: list[CameraInfo] = []
        self.episodes: list[dict[str, Any]] = []
        self.clock: list[Clock] = []
        self.enables: list[Bool] = []
        self._lock = threading.Lock()
        n.create_subscription(JointState, '/joint_states', self._add(self.joints), STREAM_SUB)
        n.create_subscription(CompressedImage, '/wrist/camera/image/compressed',
                              self._add(self.images), STREAM_SUB)
        n.create_subscription(JointState, '/wrist/extras/sim_state', self._add(self.extras),
                              STREAM_SUB)
        n.create_subscription(CameraInfo, '/wrist/camera/camera_info', self._add(self.infos),
                              LATCHED)
        n.create_subscription(String, '/sim_robot/episode',
                              lambda m: self.episodes.append(json.loads(m.data)), EVENTS)
        n.create_subscription(Clock, '/clock', self._add(self.clock), 10)
        n.create_subscription(Bool, '/policy_runner/enable', self._add(self.enables), 10)
        self.arm_pub = n.create_publisher(
            JointTrajectory, '/joint_trajectory_controller/joint_trajectory', 10)
        self.gripper_pub = n.create_publisher(
            JointTrajectory, '/gripper_controller/joint_trajectory', 10)

    def _add(self, store: list[Any]) -> Any:
        def add(msg: Any) -> None:
            with self._lock:
                store.append(msg)
        return add

    def latest_joints(self) -> tuple[list[str], np.ndarray, int]:
        with self._lock:
            return joints_of(self.joints[-1])


@pytest.fixture
def sim(ros_context: Context, executor: Executor, tmp_path: Path) -> Iterator[Any]:
    made: list[Node] = []

    def make(**params: Any) -> tuple[SimRobotNode, Listener]:
        listener = Listener(ros_context)
        node = SimRobotNode(context=ros_context, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        made.extend([listener.node, node])
        return node, listener

    yield make
    for node in made:
        node.destroy_node()


def test_every_step_publishes_joints_camera_and_extras_with_one_stamp(
        sim: Any, executor: Executor) -> None:
    node, seen = sim()
    with spinning(executor, node, seen.node):
        wait_until(lambda: len(seen.joints) >= 3 and len(seen.images) >= 3
                   and len(seen.extras) >= 3 and seen.infos, 10.0, 'the arm state')
    names, q, stamp = joints_of(seen.joints[1])
    assert names == [*node.arm.model.joint_names, GRIPPER_JOINT]
    assert q[-1] == pytest.approx(0.085)
    image_stamps = {from_time_msg(m.header.stamp) for m in seen.images}
    extras = {extras_of(m)[1]: extras_of(m)[0] for m in seen.extras}
    assert stamp in image_stamps and stamp in extras and extras[stamp].size == SIM_STATE_DIM
    assert decode_jpeg(jpeg_of(seen.images[0])[0]).shape == (480, 640, 3)
    assert seen.images[0].header.frame_id == 'wrist/camera_optical'
    assert camera_of(seen.infos[0]) == DEFAULT_CAMERA


def test_a_joint_trajectory_moves_the_arm_and_an_empty_one_stops_it(
        sim: Any, executor: Executor) -> None:
    node, seen = sim(publish_images=False)
    with spinning(executor, node, seen.node):
        wait_until(lambda: seen.joints, 10.0, 'joint states')
        names, q0, _ = seen.latest_joints()
        arm_names = names[:-1]
        target = q0[:-1] + np.linspace(0.02, 0.08, len(arm_names))
        seen.arm_pub.publish(joint_trajectory_to_msg(arm_names, [target], [0.3]))
        seen.gripper_pub.publish(joint_trajectory_to_msg([GRIPPER_JOINT], [[0.05]], [0.3]))
        wait_until(lambda: np.allclose(seen.latest_joints()[1][:-1], target), 10.0, 'target')
        assert seen.latest_joints()[1][-1] == pytest.approx(0.05)
        back = q0[:-1] - 0.3
        seen.arm_pub.publish(joint_trajectory_to_msg(arm_names, [back], [30.0]))
        wait_until(lambda: not np.allclose(seen.latest_joints()[1][:-1], target), 10.0,
                   'motion')
        seen.arm_pub.publish(JointTrajectory(joint_names=arm_names))
        stopped = None
        for _ in range(2):      # two steps after the stop, the arm stands still
            count = len(seen.joints)
            wait_until(lambda: len(seen.joints) >= count + 2, 10.0, 'more states')  # noqa: B023
            now = seen.latest_joints()[1]
            if stopped is not None:
                np.testing.assert_allclose(now, stopped)
            stopped = now
    assert not np.allclose(stopped[:-1], back)


def test_episodes_are_scored_and_the_results_written(sim: Any, executor: Executor,
                                                     tmp_path: Path) -> None:
    results = tmp_path / 'scores.json'
    node, seen = sim(publish_images=False, mode='lockstep', episodes=2, max_steps=5,
                     idle_advance_s=0.02, first_seed=3, hold_enable=True,
                     results_path=str(results))
    with spinning(executor, node, seen.node):
        wait_until(lambda: seen.joints and seen.clock, 10.0, 'the first state')
        names, q0, _ = seen.latest_joints()
        seen.arm_pub.publish(joint_trajectory_to_msg(names[:-1], [q0[:-1]], [0.1]))
        wait_until(results.exists, 20.0, 'the results')
        wait_until(lambda: len(seen.episodes) == 2, 5.0, 'episode messages')
    data = json.loads(results.read_text())
    assert data['episodes'] == 2 and data['first_seed'] == 3 and data['steps'] == [5, 5]
    assert [e['seed'] for e in seen.episodes] == [3, 4]
    assert [e['points'] for e in seen.episodes] == data['points']
    assert seen.enables and all(m.data for m in seen.enables)
    clock = [from_time_msg(m.clock) for m in seen.clock]
    assert clock == sorted(clock)
    # lockstep: states are stamped on the sim clock, whole control steps apart
    stamps = sorted({joints_of(m)[2] for m in seen.joints})
    assert len(stamps) >= 10 and all(d % (S // 10) == 0 for d in np.diff(stamps))


def test_joint_trajectory_messages_round_trip_and_bad_ones_are_refused() -> None:
    msg = joint_trajectory_to_msg(['a', 'b'], [[0.1, 0.2], [0.3, 0.4]], [0.1, 0.25])
    cmd = joint_trajectory_from_msg(msg)
    assert cmd.joint_names == ('a', 'b') and cmd.start_ns == 0 and not cmd.is_stop
    np.testing.assert_allclose(cmd.times_s, [0.1, 0.25])
    np.testing.assert_allclose(cmd.positions, [[0.1, 0.2], [0.3, 0.4]])
    assert joint_trajectory_from_msg(stop_trajectory_msg(['a', 'b'])).is_stop
    with pytest.raises(AdapterError, match='positions of shape'):
        joint_trajectory_to_msg(['a', 'b'], [[0.1]], [0.1])
    msg.points[1].positions = [0.3]
    with pytest.raises(AdapterError, match='point 1 has 1 positions'):
        joint_trajectory_from_msg(msg)
    msg.points[1].positions = [0.3, 0.4]
    msg.points[1].time_from_start.sec, msg.points[1].time_from_start.nanosec = 0, 50_000_000
    with pytest.raises(AdapterError, match='increasing'):
        joint_trajectory_from_msg(msg)
