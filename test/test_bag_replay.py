"""bag_replay over real DDS: recorded messages come back in order, bytes or remapped stamps;
a rig take's world alignment comes back latched."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from builtin_interfaces.msg import Time
from conftest import spinning, wait_until
from dataset_helpers import (
    Message,
    line_episode,
    make_meta,
    pose_at,
    robot_base_message,
    validity_message,
    write_episode,
)
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.dataset.reading.replay import schedule
from robopocket_ros.msg_adapters.transform import transform_stamped_to_msg
from robopocket_ros.nodes.bag_replay import BagReplayNode, remap_stamps
from robopocket_ros.nodes.kit.graph import message_class
from robopocket_ros.nodes.kit.qos import LATCHED, RECORD_SUB
from robopocket_ros.rig import WorldAlignment
from robopocket_ros.wire import topics

DEV = 'pocket_left'
T0 = 1_700_000_000_000_000_000
PERIOD = 33_333_333
PLAYED = ('camera/image/compressed', 'tcp_pose', 'gripper', 'robot_base')


@pytest.fixture
def root(tmp_path: Path) -> Iterator[DataRoot]:
    data = DataRoot(tmp_path / 'data')
    data.acquire()
    yield data
    data.release()


def recorded(root: DataRoot, name: str = 'ep', start: int = T0, n: int = 12) -> Path:
    msgs = [robot_base_message(DEV, pose_at(0.5), start)]
    msgs += line_episode(DEV, start, n)
    msgs.append(validity_message(DEV, [(0, start, True)], start + PERIOD))
    return write_episode(root, make_meta(name, start_ns=start), msgs).path


class Listener:
    """Raw subscriptions to the played topics; remembers bytes in arrival order."""

    def __init__(self, context: Context, device: str = DEV) -> None:
        self.node = Node('listener', context=context)
        self.got: dict[str, list[bytes]] = defaultdict(list)
        self._lock = threading.Lock()
        types = {'camera/image/compressed': 'sensor_msgs/msg/CompressedImage',
                 'tcp_pose': 'geometry_msgs/msg/PoseStamped', 'robot_base':
                 'geometry_msgs/msg/PoseStamped', 'gripper': 'sensor_msgs/msg/JointState',
                 'validity': 'diagnostic_msgs/msg/DiagnosticArray'}
        for name, msgtype in types.items():
            self.listen(f'/{device}/{name}', msgtype,
                        LATCHED if name == 'robot_base' else RECORD_SUB)

    def listen(self, topic: str, msgtype: str, qos: QoSProfile, key: str = '') -> None:
        """Keep what ``topic`` brings under ``key`` (default: the topic)."""
        def keep(data: bytes) -> None:
            with self._lock:
                self.got[key or topic].append(data)
        self.node.create_subscription(message_class(msgtype), topic, keep, qos, raw=True)


def replay(context: Context, path: Path, **params: Any) -> BagReplayNode:
    values = {'path': str(path), 'exit_when_done': False, 'delay_s': 1.0, **params}
    return BagReplayNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in values.items()])


def recorded_bytes(path: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = defaultdict(list)
    with EpisodeReader(path) as reader:
        for msg in reader.messages():
            out[msg.topic].append(msg.data)
    return out


def test_replay_reproduces_the_recorded_bytes_in_order(
        ros_context: Context, executor: SingleThreadedExecutor, root: DataRoot) -> None:
    bag = recorded(root)
    listener = Listener(ros_context)
    with spinning(executor, listener.node):
        node = replay(ros_context, bag, remap_stamps=False)
        try:
            wait_until(node.done.is_set, 20, 'replay done')
            wait_until(lambda: len(listener.got[f'/{DEV}/gripper']) == 12, 10, 'last frames')
        finally:
            node.destroy_node()
    want = recorded_bytes(bag)
    for name in PLAYED:
        topic = f'/{DEV}/{name}'
        assert listener.got[topic] == want[topic], topic
    assert listener.got[f'/{DEV}/validity'] == []  # the validator's output is not replayed
    assert node.published == 12 * 3 + 1


def test_replay_remaps_stamps_to_now_keeping_their_spacing_scaled_by_rate(
        ros_context: Context, executor: SingleThreadedExecutor, root: DataRoot) -> None:
    bag = recorded(root)
    listener = Listener(ros_context)
    before = time.time_ns()
    with spinning(executor, listener.node):
        node = replay(ros_context, bag, rate=2.0)
        try:
            wait_until(node.done.is_set, 20, 'replay done')
            wait_until(lambda: len(listener.got[f'/{DEV}/tcp_pose']) == 12, 10, 'poses')
        finally:
            node.destroy_node()
    stamps = []
    for data in listener.got[f'/{DEV}/tcp_pose']:
        msg = deserialize_message(data, PoseStamped)
        stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    assert stamps[0] >= before
    assert [s - stamps[0] for s in stamps] == [round(i * PERIOD / 2) for i in range(12)]


def test_start_offset_skips_frames_but_keeps_latched_state_and_device_is_retargeted(
        ros_context: Context, executor: SingleThreadedExecutor, root: DataRoot) -> None:
    bag = recorded(root)
    listener = Listener(ros_context, device='replayed')
    with spinning(executor, listener.node):
        node = replay(ros_context, bag, remap_stamps=False, start_offset_s=0.19,
                      device='replayed')
        try:
            wait_until(node.done.is_set, 20, 'replay done')
            wait_until(lambda: len(listener.got['/replayed/tcp_pose']) == 6, 10, 'poses')
        finally:
            node.destroy_node()
    want = recorded_bytes(bag)
    # frames 6..11 are at or after 190 ms; the robot base recorded at 0 is still played
    assert listener.got['/replayed/tcp_pose'] == want[f'/{DEV}/tcp_pose'][6:]
    assert listener.got['/replayed/robot_base'] == want[f'/{DEV}/robot_base']


def test_a_data_root_plays_its_episodes_in_start_order(
        ros_context: Context, executor: SingleThreadedExecutor, root: DataRoot) -> None:
    second = recorded(root, 'b', start=T0 + 10**9, n=3)
    first = recorded(root, 'a', start=T0, n=4)
    listener = Listener(ros_context)
    with spinning(executor, listener.node):
        node = replay(ros_context, root.root, remap_stamps=False, rate=4.0)
        try:
            wait_until(node.done.is_set, 20, 'replay done')
            wait_until(lambda: len(listener.got[f'/{DEV}/tcp_pose']) == 7, 10, 'poses')
        finally:
            node.destroy_node()
    topic = f'/{DEV}/tcp_pose'
    assert listener.got[topic] == recorded_bytes(first)[topic] + recorded_bytes(second)[topic]


def test_remap_stamps_rewrites_nested_stamps() -> None:
    path = PathMsg()
    path.header.stamp = Time(sec=10, nanosec=5)
    for sec in (11, 12):
        pose = PoseStamped()
        pose.header.stamp = Time(sec=sec, nanosec=0)
        path.poses.append(pose)
    remap_stamps(path, lambda ns: ns + 1_500_000_000)
    assert (path.header.stamp.sec, path.header.stamp.nanosec) == (11, 500_000_005)
    assert [(p.header.stamp.sec, p.header.stamp.nanosec) for p in path.poses] == [
        (12, 500_000_000), (13, 500_000_000)]


def test_remap_stamps_rewrites_the_stamp_of_an_extras_message() -> None:
    from robopocket_ros.msg_adapters.extras import extras_to_msg
    from robopocket_ros.wire.decode import extras_of

    msg = remap_stamps(extras_to_msg([0.5, 2.0], 10 * 10**9, 'force'),
                       lambda ns: ns + 1_500_000_000)
    values, stamp = extras_of(msg)
    assert stamp == 11_500_000_000
    assert values.tolist() == [0.5, 2.0]


def test_offline_pi_a_replayed_session_is_checked_by_the_validator(
        ros_context: Context, executor: SingleThreadedExecutor, root: DataRoot) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    from robopocket_ros.nodes.validator import ValidatorNode
    from robopocket_ros.wire.decode import verdicts_of

    bag = recorded(root, n=20)
    listener = Listener(ros_context)
    validator = ValidatorNode(context=ros_context, parameter_overrides=[
        Parameter('discovery_period_s', value=0.1)])
    with spinning(executor, listener.node, validator):
        node = replay(ros_context, bag, delay_s=3.0)
        try:
            wait_until(lambda: listener.node.count_subscribers(f'/{DEV}/tcp_pose') >= 2, 3,
                       'the validator subscribed before the replay starts')
            wait_until(node.done.is_set, 20, 'replay done')
            wait_until(lambda: len([v for d in listener.got[f'/{DEV}/validity']
                                    for v in verdicts_of(
                                        deserialize_message(d, DiagnosticArray))]) >= 20,
                       15, 'a verdict per replayed frame')
        finally:
            node.destroy_node()
            validator.destroy_node()
    verdicts = [v for d in listener.got[f'/{DEV}/validity']
                for v in verdicts_of(deserialize_message(d, DiagnosticArray))]
    replayed = [deserialize_message(d, PoseStamped).header.stamp
                for d in listener.got[f'/{DEV}/tcp_pose']]
    assert sorted(v.stamp_ns for v in verdicts) == [s.sec * 10**9 + s.nanosec
                                                     for s in replayed]
    assert {v.device for v in verdicts} == {DEV}


# -- a rig take: its world alignment is played too ---------------------------------------------

RIGHT, RIG = 'pocket_right', 'bench'
TRANSFORM_T = 'geometry_msgs/msg/TransformStamped'
RIG_TOPICS = {topics.rig_topic(RIG, topics.RIG_RIGHT_IN_LEFT): TRANSFORM_T,
              topics.rig_topic(RIG, topics.RIG_ALIGNMENT): 'std_msgs/msg/String'}
MID_TAKE = 6 * PERIOD + 1
"""When the rig's second alignment was published, after the start (ns)."""


def alignment_messages(x: float, log_ns: int) -> list[Message]:
    """Both topics of the rig's world alignment as the aligner publishes them: the right
    phone's world ``x`` m along the left phone's x axis."""
    world = pose_at(x)
    transform = transform_stamped_to_msg(world, log_ns, topics.device_world_frame(DEV),
                                         topics.device_world_frame(RIGHT))
    text = WorldAlignment(RIG, DEV, RIGHT, world, 0.001, 0.1, {'left': 10, 'right': 10},
                          log_ns).to_json()
    return [(topic, msgtype, serialize_message(
        transform if msgtype == TRANSFORM_T else String(data=text)), log_ns)
        for topic, msgtype in RIG_TOPICS.items()]


def rig_recorded(root: DataRoot, n: int = 12) -> Path:
    """A rig take of both arms (no images) whose alignment changed mid-take; no QoS
    recorded (a bag written elsewhere), so latching is the replay's own rule."""
    msgs = [robot_base_message(d, pose_at(0.5), T0) for d in (DEV, RIGHT)]
    msgs += alignment_messages(0.8, T0) + alignment_messages(0.9, T0 + MID_TAKE)
    for device in (DEV, RIGHT):
        msgs += line_episode(device, T0, n, images=False)
    meta = make_meta('rig', start_ns=T0, devices=(DEV, RIGHT), rig=RIG, arm='left',
                     alignment='recorded')
    return write_episode(root, meta, sorted(msgs, key=lambda m: m[3])).path


def test_a_rig_takes_alignment_is_scheduled_held_through_an_offset_and_not_under_one_device(
        root: DataRoot) -> None:
    with EpisodeReader(rig_recorded(root)) as reader:
        plain = [(s.due_ns, s.message.topic) for s in schedule(reader)
                 if s.message.topic in RIG_TOPICS]
        skipped = [(s.due_ns, s.message.topic, s.message.log_ns)
                   for s in schedule(reader, start_offset_s=0.1)]
        renamed = {s.message.topic for s in schedule(reader, device='replayed')}
    assert sorted(plain) == sorted([(0, t) for t in RIG_TOPICS]
                                   + [(MID_TAKE, t) for t in RIG_TOPICS])
    # the alignment in force at the offset comes first, with the other latched state
    assert {(t, log) for due, t, log in skipped if due == 0 and t in RIG_TOPICS} == {
        (t, T0) for t in RIG_TOPICS}
    assert [(due, log) for due, t, log in skipped if t in RIG_TOPICS and log > T0] == [
        (MID_TAKE - 100_000_000, T0 + MID_TAKE)] * 2
    # renamed to one device it is no rig: its alignment would join devices not played
    assert not renamed & set(RIG_TOPICS)
    assert {f'/{d}/tcp_pose' for d in (DEV, RIGHT)} <= renamed


def test_a_replayed_rig_take_plays_its_alignment_latched_at_its_recorded_times(
        ros_context: Context, executor: SingleThreadedExecutor, root: DataRoot) -> None:
    bag = rig_recorded(root)
    listener = Listener(ros_context)
    for topic, msgtype in RIG_TOPICS.items():
        listener.listen(topic, msgtype, RECORD_SUB)
    with spinning(executor, listener.node):
        node = replay(ros_context, bag, remap_stamps=False)
        try:
            wait_until(node.done.is_set, 20, 'replay done')
            wait_until(lambda: all(len(listener.got[t]) == 2 for t in RIG_TOPICS), 10,
                       'both alignments')
            for topic, msgtype in RIG_TOPICS.items():      # a node joining late
                listener.listen(topic, msgtype, LATCHED, key=f'late {topic}')
            wait_until(lambda: all(listener.got[f'late {t}'] for t in RIG_TOPICS), 10,
                       'the latched alignment')
        finally:
            node.destroy_node()
    want = recorded_bytes(bag)
    for topic in RIG_TOPICS:
        assert listener.got[topic] == want[topic], topic
        assert listener.got[f'late {topic}'] == want[topic][-1:], topic   # the one in force
    assert node.published == 2 * (1 + 12 * 2) + 4


def test_replay_waits_for_a_late_subscriber_and_every_frame_reaches_it(
        ros_context: Context, executor: SingleThreadedExecutor, root: DataRoot) -> None:
    """Offline PI must see every frame: with ``wait_for_subscribers`` a subscriber that
    joins after the node started still gets the first pose, and the summary says the
    subscribers acknowledged everything."""
    bags = [recorded(root, f'ep{i}', T0 + i * 10**10, n=20) for i in range(3)]
    node = replay(ros_context, bags[0].parent, delay_s=0.0, wait_for_subscribers=1,
                  wait_timeout_s=120.0)
    try:
        time.sleep(1.5)                    # the replay waits: nobody listens yet
        assert node.published == 0
        listener = Listener(ros_context)
        with spinning(executor, listener.node):
            wait_until(node.done.is_set, 60, 'replay done')
            wait_until(lambda: len(listener.got[f'/{DEV}/tcp_pose']) == 60, 20, 'every pose')
    finally:
        node.destroy_node()
    assert len(listener.got[f'/{DEV}/gripper']) == 60
    assert node.published_by_topic[f'/{DEV}/tcp_pose'] == 60
    pose_line = next(line for line in node.summary if f'/{DEV}/tcp_pose:' in line)
    assert pose_line.endswith('60 messages, 1 subscriber(s), all acknowledged'), node.summary
