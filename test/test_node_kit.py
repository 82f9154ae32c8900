"""nodes/kit/ (logs, graph, qos) on real rclpy nodes: core logs on /rosout, device
discovery, message classes and the QoS the recorder and the replayer mirror."""

from __future__ import annotations

import logging

from conftest import spin_until, spinning, wait_until
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Log
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from robopocket_ros.nodes.kit.graph import message_class, watch_devices
from robopocket_ros.nodes.kit.logs import core_logs_to
from robopocket_ros.nodes.kit.qos import (
    LATCHED,
    RECORD_BACKLOG,
    STREAM_PUB,
    STREAM_SUB,
    mirror,
    qos_from_rosbags,
    qos_to_rosbags,
)
from robopocket_ros.wire import topics


def test_a_core_log_record_emitted_inside_a_node_appears_on_rosout(
        ros_context: Context, executor: SingleThreadedExecutor) -> None:
    node = Node('kit_logger', context=ros_context)
    listener = Node('rosout_listener', context=ros_context)
    seen: list[Log] = []
    listener.create_subscription(Log, '/rosout', seen.append, QoSProfile(depth=100))
    core = logging.getLogger('robopocket_ros.dataset.recording.recorder')
    with spinning(executor, listener):
        with core_logs_to(node):
            wait_until(lambda: node.count_subscribers('/rosout') > 0, 10, 'the /rosout listener')

            def logged() -> bool:
                core.info('saved episode e1 (30 frames)')
                return any('saved episode e1' in m.msg and m.name == 'kit_logger'
                           for m in list(seen))

            wait_until(logged, 10, 'the core INFO line on /rosout')
        hit = next(m for m in list(seen) if 'saved episode e1' in m.msg)
        assert hit.level == Log.INFO
        assert hit.msg.startswith('[robopocket_ros.dataset.recording.recorder] ')
    assert not logging.getLogger('robopocket_ros').handlers  # removed after the block
    node.destroy_node()
    listener.destroy_node()


def test_watch_devices_reports_per_device_topics_of_the_wanted_devices(
        ros_context: Context, executor: SingleThreadedExecutor) -> None:
    source = Node('kit_source', context=ros_context)
    for device in ('pocket_left', 'pocket_right'):
        source.create_publisher(PoseStamped, topics.device_topic(device, topics.TCP_POSE), 1)
    source.create_publisher(String, '/not_a_device_topic_', 1)
    watcher = Node('kit_watcher', context=ros_context)
    found: set[tuple[str, str, str]] = set()
    watch_devices(watcher, 0.05, lambda d, n, t, types: found.add((d, n, types[0])),
                  only=['pocket_left'])
    executor.add_node(watcher)
    spin_until(executor, lambda: bool(found), 10, 'the left device')
    assert found == {('pocket_left', topics.TCP_POSE, 'geometry_msgs/msg/PoseStamped')}
    source.destroy_node()
    watcher.destroy_node()


def test_message_class_imports_a_type_by_name() -> None:
    assert message_class('geometry_msgs/msg/PoseStamped') is PoseStamped


def test_mirror_follows_what_the_publishers_offer() -> None:
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    best_effort = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
    assert mirror([latched, latched], RECORD_BACKLOG) is LATCHED
    assert mirror([STREAM_PUB, best_effort], RECORD_BACKLOG) is STREAM_SUB
    assert mirror([STREAM_PUB], RECORD_BACKLOG) is RECORD_BACKLOG
    assert mirror([], STREAM_PUB) is STREAM_PUB


def test_a_recorded_qos_mirrors_as_the_offered_one() -> None:
    for offered in (LATCHED, STREAM_PUB, STREAM_SUB):
        back = qos_from_rosbags(qos_to_rosbags(offered))
        assert (back.reliability, back.durability) == (offered.reliability, offered.durability)
        assert mirror([back], STREAM_PUB) is mirror([offered], STREAM_PUB)
