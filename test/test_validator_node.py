"""The validator node through DDS: poses in, validity and joint states out, several devices."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterator

import numpy as np
import pytest
from conftest import spin_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from robopocket_ros.domain.verdict import Verdict
from robopocket_ros.kinematics import RobotModel
from robopocket_ros.msg_adapters.diagnostics import tracking_to_status
from robopocket_ros.msg_adapters.gripper import gripper_to_msg
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_PUB
from robopocket_ros.nodes.validator import ValidatorNode
from robopocket_ros.util.paths import config_file
from robopocket_ros.validator.defaults import RIZON4_HOME
from robopocket_ros.wire import topics
from robopocket_ros.wire.decode import joints_of, verdicts_of

DT_NS = 16_666_667
T0_NS = 5_000_000_000


class FakeBridge:
    """Publishes what the phone bridge publishes for some devices; records what comes back."""

    def __init__(self, context: Context, devices: list[str]) -> None:
        self.node = Node('fake_bridge', context=context)
        self.poses = {d: self.node.create_publisher(
            PoseStamped, topics.device_topic(d, topics.TCP_POSE), STREAM_PUB) for d in devices}
        self.tracking = {d: self.node.create_publisher(
            DiagnosticStatus, topics.device_topic(d, topics.TRACKING), STREAM_PUB)
            for d in devices}
        self.gripper = {d: self.node.create_publisher(
            JointState, topics.device_topic(d, topics.GRIPPER), STREAM_PUB) for d in devices}
        self.bases = {d: self.node.create_publisher(
            PoseStamped, topics.device_topic(d, topics.ROBOT_BASE), LATCHED) for d in devices}
        self.verdicts: dict[str, list[Verdict]] = defaultdict(list)
        self.joints: dict[str, list[tuple[list[str], np.ndarray, int]]] = defaultdict(list)
        for d in devices:
            self.node.create_subscription(
                DiagnosticArray, topics.device_topic(d, topics.VALIDITY),
                lambda msg, d=d: self.verdicts[d].extend(verdicts_of(msg)), EVENTS)
            self.node.create_subscription(
                JointState, topics.device_topic(d, topics.JOINT_STATES),
                lambda msg, d=d: self.joints[d].append(joints_of(msg)), STREAM_PUB)
        self.sent: dict[str, list[int]] = defaultdict(list)
        self._waited = 0

    def ready(self, *devices: str, patience: int = 25) -> bool:
        """True when the last frame sent to each device has its verdict (or seems lost).

        Sending in lockstep keeps the best-effort queues short, so no frame is dropped
        between the test's publisher and the validator once they are matched.
        """
        def answered(device: str) -> bool:
            sent, got = self.sent[device], self.verdicts[device]
            return not sent or bool(got and got[-1].stamp_ns == sent[-1])

        self._waited += 1
        if all(answered(d) for d in devices) or self._waited >= patience:
            self._waited = 0
            return True
        return False

    def send(self, device: str, pose: np.ndarray, stamp_ns: int) -> None:
        self.tracking[device].publish(tracking_to_status(device, 'normal', 300, stamp_ns))
        self.gripper[device].publish(gripper_to_msg(0.04, stamp_ns))
        self.poses[device].publish(pose_stamped_to_msg(pose, stamp_ns, 'world'))
        self.sent[device].append(stamp_ns)


@pytest.fixture
def model() -> RobotModel:
    return RobotModel(config_file('rizon4_robotiq.urdf'))


@pytest.fixture
def validator_factory(ros_context: Context) -> Iterator[object]:
    nodes: list[ValidatorNode] = []

    def make(**overrides: object) -> ValidatorNode:
        params = [Parameter('discovery_period_s', value=0.1)]
        params += [Parameter(k, value=v) for k, v in overrides.items()]
        node = ValidatorNode(context=ros_context, parameter_overrides=params)
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        node.destroy_node()


def circle(model: RobotModel, k: int) -> np.ndarray:
    pose = model.fk(np.array(RIZON4_HOME))
    t = k * DT_NS * 1e-9
    pose[:3, 3] += [0.05 * math.sin(t * math.pi), 0.05 * (1 - math.cos(t * math.pi)), 0.0]
    return pose


def test_two_devices_get_their_own_verdicts_and_joint_states(
        ros_context: Context, executor: SingleThreadedExecutor, model: RobotModel,
        validator_factory: object) -> None:
    validator = validator_factory()  # type: ignore[operator]
    bridge = FakeBridge(ros_context, ['pocket_left', 'pocket_right'])
    far = np.eye(4)
    far[:3, 3] = [10.0, 0.0, 0.0]  # the right phone put its robot 10 m away
    bridge.bases['pocket_right'].publish(pose_stamped_to_msg(far, T0_NS, 'world'))
    executor.add_node(validator)
    executor.add_node(bridge.node)
    k = 0

    def step() -> bool:
        nonlocal k
        if bridge.ready('pocket_left', 'pocket_right'):
            stamp = T0_NS + k * DT_NS
            bridge.send('pocket_left', circle(model, k), stamp)
            bridge.send('pocket_right', circle(model, k), stamp)
            k += 1
        right = bridge.verdicts['pocket_right']
        return (len(bridge.verdicts['pocket_left']) >= 30 and len(bridge.joints['pocket_left'])
                >= 30 and sum('out_of_workspace' in v.reasons for v in right) >= 10)

    spin_until(executor, step, timeout=30.0, what='verdicts from both devices')
    assert set(validator.devices) == {'pocket_left', 'pocket_right'}

    left = bridge.verdicts['pocket_left']
    assert all(v.device == 'pocket_left' for v in left)
    assert [v.reasons for v in left if v.reasons] == []
    # Verdicts carry the exact tcp_pose stamp, and seq counts the checked frames from 0.
    assert {v.stamp_ns for v in left} <= set(bridge.sent['pocket_left'])
    assert [v.seq for v in left] == list(range(left[0].seq, left[0].seq + len(left)))
    assert [v.stamp_ns for v in left] == sorted(v.stamp_ns for v in left)
    assert left[-1].metrics['gripper_width'] == 0.04

    names, positions, stamp = bridge.joints['pocket_left'][-1]
    assert names == [f'joint{i}' for i in range(1, 8)]
    k_sent = (stamp - T0_NS) // DT_NS
    np.testing.assert_allclose(model.fk(positions)[:3, 3], circle(model, k_sent)[:3, 3],
                               atol=1e-3)
    same = [v for v in left if v.stamp_ns == stamp]
    assert same and same[0].joints == pytest.approx(tuple(positions))

    right = bridge.verdicts['pocket_right']
    assert all(v.device == 'pocket_right' for v in right)
    first_far = next(i for i, v in enumerate(right) if 'out_of_workspace' in v.reasons)
    assert all(v.reasons == ('out_of_workspace',) and v.joints is None
               for v in right[first_far:])


def test_devices_parameter_restricts_the_fleet(
        ros_context: Context, executor: SingleThreadedExecutor, model: RobotModel,
        validator_factory: object) -> None:
    validator = validator_factory(devices=['pocket_left'])  # type: ignore[operator]
    bridge = FakeBridge(ros_context, ['pocket_left', 'pocket_right'])
    executor.add_node(validator)
    executor.add_node(bridge.node)
    k = 0

    def step() -> bool:
        nonlocal k
        if bridge.ready('pocket_left'):
            for device in ('pocket_left', 'pocket_right'):
                bridge.send(device, circle(model, k), T0_NS + k * DT_NS)
            k += 1
        return len(bridge.verdicts['pocket_left']) >= 10

    spin_until(executor, step, timeout=30.0, what='verdicts for the listed device')
    assert validator.devices == ('pocket_left',)
    assert bridge.verdicts['pocket_right'] == []


def test_unusable_pose_gets_a_bad_pose_verdict(
        ros_context: Context, executor: SingleThreadedExecutor, model: RobotModel,
        validator_factory: object) -> None:
    validator = validator_factory(devices=['pocket_left'])  # type: ignore[operator]
    bridge = FakeBridge(ros_context, ['pocket_left'])
    executor.add_node(validator)
    executor.add_node(bridge.node)
    k = 0

    def step() -> bool:
        nonlocal k
        msg = pose_stamped_to_msg(circle(model, k), T0_NS + k * DT_NS, 'world')
        msg.pose.orientation.w = float('nan')
        bridge.poses['pocket_left'].publish(msg)
        k += 1
        return len(bridge.verdicts['pocket_left']) >= 3

    spin_until(executor, step, timeout=30.0, what='bad_pose verdicts')
    assert all(v.reasons == ('bad_pose',) and not v.valid
               for v in bridge.verdicts['pocket_left'])


def test_pose_outside_the_world_frame_gets_a_wrong_frame_verdict(
        ros_context: Context, executor: SingleThreadedExecutor, model: RobotModel,
        validator_factory: object) -> None:
    validator = validator_factory(devices=['pocket_left'])  # type: ignore[operator]
    bridge = FakeBridge(ros_context, ['pocket_left'])
    executor.add_node(validator)
    executor.add_node(bridge.node)
    k = 0

    def step() -> bool:
        nonlocal k
        stamp = T0_NS + k * DT_NS
        bridge.poses['pocket_left'].publish(pose_stamped_to_msg(circle(model, k), stamp, 'map'))
        k += 1
        return len(bridge.verdicts['pocket_left']) >= 3

    spin_until(executor, step, timeout=30.0, what='wrong_frame verdicts')
    assert all(v.reasons == ('wrong_frame',) and not v.valid and v.joints is None
               for v in bridge.verdicts['pocket_left'])
    assert bridge.joints['pocket_left'] == []


def test_tracking_of_the_same_stamp_is_used_and_a_frame_missing_it_is_answered_incomplete(
        ros_context: Context, executor: SingleThreadedExecutor, model: RobotModel,
        validator_factory: object) -> None:
    """Frame k's tracking arrives after its pose, and frame k's pose is checked with frame
    k's state (not the state last received); a frame whose tracking never comes gets an
    incomplete_frame verdict once a newer frame completes."""
    validator = validator_factory(devices=['pocket_left'])  # type: ignore[operator]
    bridge = FakeBridge(ros_context, ['pocket_left'])
    executor.add_node(validator)
    executor.add_node(bridge.node)
    dev = 'pocket_left'
    stamps = [T0_NS + k * DT_NS for k in range(4)]
    states = ['normal', 'limited_relocalizing', None, 'normal']   # frame 2: tracking lost

    def publish_all() -> None:
        for k, (stamp, state) in enumerate(zip(stamps, states, strict=True)):
            bridge.gripper[dev].publish(gripper_to_msg(0.04, stamp))
            bridge.poses[dev].publish(pose_stamped_to_msg(circle(model, k), stamp, 'world'))
            if state is not None:
                bridge.tracking[dev].publish(tracking_to_status(dev, state, 300, stamp))

    # Warm up until the device's tracking has been seen (from then on a frame waits for its
    # tracking status), then send the frames once.
    warm = T0_NS - DT_NS

    def warmed_up() -> bool:
        if not bridge.verdicts[dev]:
            bridge.send(dev, circle(model, 0), warm)
        return bool(bridge.verdicts[dev]) and validator._devices[dev].intake.join.need_tracking

    spin_until(executor, warmed_up, timeout=20.0, what='a first verdict')
    publish_all()
    spin_until(executor, lambda: len({v.stamp_ns for v in bridge.verdicts[dev]} - {warm}) == 4,
               timeout=20.0, what='a verdict for each of the four frames')
    by_stamp = {v.stamp_ns: v for v in bridge.verdicts[dev] if v.stamp_ns != warm}
    assert set(by_stamp) == set(stamps)
    assert by_stamp[stamps[0]].valid and by_stamp[stamps[0]].reasons == ()
    assert by_stamp[stamps[1]].reasons == ('tracking_limited_relocalizing',)
    assert by_stamp[stamps[2]].reasons == ('incomplete_frame',)
    assert not by_stamp[stamps[2]].valid


def test_a_burst_into_a_tiny_queue_gets_a_verdict_for_every_frame(
        ros_context: Context, executor: SingleThreadedExecutor, model: RobotModel,
        validator_factory: object) -> None:
    """queue_size 1 and bursts of 4 frames (the reader history holds 5, so DDS drops none):
    the frames the worker has no room for are answered validator_overloaded at once, the
    others checked; every stamp gets exactly one verdict."""
    validator = validator_factory(queue_size=1)  # type: ignore[operator]
    bridge = FakeBridge(ros_context, ['pocket_left'])
    executor.add_node(validator)
    executor.add_node(bridge.node)
    spin_until(executor, lambda: validator.devices == ('pocket_left',), timeout=20.0,
               what='the device discovered')
    spin_until(executor, lambda: bridge.node.count_subscribers('/pocket_left/tcp_pose') > 0
               and bridge.node.count_publishers('/pocket_left/validity') > 0, timeout=20.0,
               what='the topics matched')
    # one frame first: from it on, frames wait for their tracking status
    bridge.send('pocket_left', circle(model, 0), T0_NS)
    spin_until(executor, lambda: bridge.verdicts['pocket_left'], timeout=20.0,
               what='the first verdict')
    verdicts = bridge.verdicts['pocket_left']
    for burst in range(25):
        for i in range(4):
            k = 1 + burst * 4 + i
            bridge.send('pocket_left', circle(model, k), T0_NS + k * DT_NS)
        spin_until(executor, lambda: {v.stamp_ns for v in verdicts}
                   >= set(bridge.sent['pocket_left']), timeout=20.0,
                   what=f'verdicts of burst {burst}')
    for _ in range(25):                     # a duplicate verdict would come in now
        executor.spin_once(timeout_sec=0.02)
    stamps = [v.stamp_ns for v in verdicts]
    assert sorted(stamps) == sorted(bridge.sent['pocket_left'])     # one each, none lost
    overloaded = [v for v in verdicts if v.reasons == ('validator_overloaded',)]
    checked = [v for v in verdicts if 'validator_overloaded' not in v.reasons]
    assert overloaded and checked
    assert all(v.reasons == () and v.joints is not None for v in checked)
    assert all(not v.valid and v.joints is None for v in overloaded)
