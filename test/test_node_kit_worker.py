"""The nodes' one background-thread pattern and one discovery, with a real node and graph."""

from __future__ import annotations

import threading

from conftest import spin_until
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String

from robopocket_ros.nodes.kit.graph import GraphWatch
from robopocket_ros.nodes.kit.qos import EVENTS
from robopocket_ros.nodes.kit.worker import NodeWorker


def test_a_worker_stops_when_asked_and_is_named_when_it_does_not(ros_context: Context) -> None:
    node = Node('worker_probe', context=ros_context)
    try:
        ran = threading.Event()

        def body(stopping: threading.Event) -> None:
            ran.set()
            stopping.wait()

        worker = NodeWorker(node.get_logger(), 'probe-worker', body).start()
        assert ran.wait(10) and worker.native_id is not None
        assert worker.stop(10.0)
        release = threading.Event()
        stuck = NodeWorker(node.get_logger(), 'stuck-worker', lambda _: release.wait()).start()
        assert not stuck.stop(0.1)             # it ignores the request: named, not waited for
        release.set()
        failing = NodeWorker(node.get_logger(), 'failing-worker',
                             lambda _: 1 / 0).start()   # an exception ends it, logged
        assert failing.stop(10.0)
    finally:
        node.destroy_node()


def test_the_graph_watch_offers_a_new_topic_until_it_is_handled_and_again_when_forgotten(
        ros_context: Context, executor: SingleThreadedExecutor) -> None:
    node = Node('graph_probe', context=ros_context)
    offered: list[str] = []
    handle = {'ready': False}

    def on_new(topic: str, _types: list[str]) -> bool:
        if topic == '/probe/topic':
            offered.append(topic)
            return handle['ready']
        return True

    watch = GraphWatch(node, on_new)
    publisher = node.create_publisher(String, '/probe/topic', EVENTS)
    executor.add_node(node)
    try:
        spin_until(executor, lambda: (watch.look(), bool(offered))[1], 20, 'the new topic')
        watch.look()
        assert len(offered) == 2                # not handled: offered again
        handle['ready'] = True
        watch.look()
        watch.look()
        assert len(offered) == 3                # handled once: not offered again
        watch.forget(['/probe/topic'])
        watch.look()
        assert len(offered) == 4
    finally:
        node.destroy_publisher(publisher)
        node.destroy_node()
