"""``robopocket demo``: the whole RoboPocket loop on one machine with simulated phones
(docs/demo.md). ROS-free: it launches the nodes as processes and talks to them through the
phone bridge's WebSocket and the trainer's state files."""

from robopocket_ros.demo.errors import DemoError
from robopocket_ros.demo.plan import DemoPlan
from robopocket_ros.demo.run import run_demo

__all__ = ['DemoError', 'DemoPlan', 'run_demo']
