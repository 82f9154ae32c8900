"""The validator node through DDS: poses in, validity and joint states out, several devices."""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict
from collections.abc import Iterator

import numpy as np
import pytest
import yaml
from conftest import spin_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from msg_adapters.diagnostics import tracking_to_status, verdicts_from_array
from msg_adapters.gripper import gripper_to_msg, joints_from_msg
from msg_adapters.pose import pose_stamped_to_msg
from nodes.parameters import config_defaults
from nodes.qos import EVENTS, LATCHED, STREAM_PUB
from nodes.validator import RIZON4_HOME, ValidatorConfig, ValidatorNode
from robopocket_ros.kinematics import RobotModel
from robopocket_ros.paths import config_file
from robopocket_ros.verdict import Verdict
from robopocket_ros.wire import topics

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
                lambda msg, d=d: self.verdicts[d].extend(verdicts_from_array(msg)), EVENTS)
            self.node.create_subscription(
                JointState, topics.device_topic(d, topics.JOINT_STATES),
                lambda msg, d=d: self.joints[d].append(joints_from_msg(msg)), STREAM_PUB)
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


def test_config_yaml_equals_the_dataclass_defaults() -> None:
    with open(config_file('validator.yaml')) as f:
        loaded = yaml.safe_load(f)['validator']['ros__parameters']
    assert loaded == config_defaults(ValidatorConfig)
    assert [f.name for f in dataclasses.fields(ValidatorConfig)] == list(loaded)
