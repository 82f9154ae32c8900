"""``robopocket param`` and ``robopocket topics`` (the ``ros2`` CLI a PyPI-only install
lacks) against a real node on loopback DDS, and ``robopocket episodes info``."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from dataset_helpers import line_episode, make_meta, write_episode
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String

from robopocket_ros.dataset import DataRoot

CLI = [sys.executable, '-c', 'from robopocket_ros.cli import main; main()']


def _cli(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], env=env, capture_output=True, text=True,
                          timeout=120, check=False)


@pytest.fixture
def lab_node(ros_context: Context) -> Iterator[Node]:
    """A node with a live and a read-only parameter and one publisher, spun in a thread."""
    node = Node('lab_node', context=ros_context)
    node.declare_parameter('rate', 5.0, ParameterDescriptor(
        description='how fast', floating_point_range=[
            FloatingPointRange(from_value=0.0, to_value=10.0, step=0.0)]))
    node.declare_parameter('name', 'left', ParameterDescriptor(read_only=True))
    node.create_publisher(String, '/lab/hello', 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield node
    finally:
        stop.set()
        thread.join(timeout=5)
        executor.shutdown()


def test_param_lists_gets_sets_and_describes_a_running_node(
        lab_node: Node, ros_env: dict[str, str]) -> None:
    listed = _cli(ros_env, 'param', 'list', 'lab_node')
    assert listed.returncode == 0, listed.stderr
    assert {'rate', 'name'} <= set(listed.stdout.split())
    got = _cli(ros_env, 'param', 'get', 'lab_node', 'rate', 'nothing')
    assert got.stdout.splitlines() == ['rate: 5.0', 'nothing: (not declared)']
    done = _cli(ros_env, 'param', 'set', 'lab_node', 'rate', '7.5')
    assert (done.returncode, done.stdout.strip()) == (0, 'set rate: done')
    assert lab_node.get_parameter('rate').value == 7.5
    refused = _cli(ros_env, 'param', 'set', 'lab_node', 'name', 'right')
    assert refused.returncode == 1 and 'refused' in refused.stdout
    assert lab_node.get_parameter('name').value == 'left'
    described = _cli(ros_env, 'param', 'describe', 'lab_node', 'rate', 'name')
    assert described.stdout.splitlines() == ['rate (double) [0.0 … 10.0]: how fast',
                                             'name (string, read-only)']


def test_topics_lists_the_graph_and_a_missing_node_is_one_line(
        lab_node: Node, ros_env: dict[str, str]) -> None:
    found = _cli(ros_env, 'topics', '--wait', '10')      # discovery on a loaded machine
    assert found.returncode == 0, found.stderr
    assert '/lab/hello [std_msgs/msg/String]' in found.stdout.splitlines()
    missing = _cli(ros_env, 'param', 'list', 'nobody', '--timeout', '2')
    assert missing.returncode == 1
    assert missing.stderr.strip().splitlines() == [
        "robopocket param: node 'nobody' not found (its parameter services did not appear "
        'within 2 s; same ROS_DOMAIN_ID?)']


def test_episodes_info_prints_what_the_bag_holds(tmp_path: Path) -> None:
    root = DataRoot(tmp_path)
    root.acquire()
    try:
        write_episode(root, make_meta('take-1', user='ana'),
                      line_episode('pocket_left', 10**18, 30))
    finally:
        root.release()
    info = _cli(dict(os.environ), 'episodes', 'info', 'take-1', '--data-root', str(tmp_path))
    assert info.returncode == 0, info.stderr
    lines = info.stdout.splitlines()
    assert 'Messages:     120' in lines         # image, pose, gripper and tf per frame
    assert '  /pocket_left/camera/image/compressed  sensor_msgs/msg/CompressedImage  30 msgs' \
        in lines
    assert lines[-1].startswith('Robopocket:   demo, complete, device pocket_left, user ana')
    unknown = _cli(dict(os.environ), 'episodes', 'info', 'take-2', '--data-root', str(tmp_path))
    assert unknown.returncode == 2 and "no episode 'take-2'" in unknown.stderr
