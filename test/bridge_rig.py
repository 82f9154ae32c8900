"""Test rig for the phone bridge: the node spinning in a thread, a DDS collector, phones."""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from conftest import spinning
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.nodes.kit.qos import LATCHED, RECORD_SUB
from robopocket_ros.nodes.phone_bridge import PhoneBridgeNode
from robopocket_ros.phone import PhoneClient
from robopocket_ros.protocol import Pose7

TOKEN = 'test-token-3f9a'
CAMERA = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0, (0.1, 0.01, 0.0, 0.0))
TCP_IN_CAMERA: Pose7 = (0.0, -0.05, -0.12, 0.0, 0.0, 0.0, 1.0)
JPEG = encode_jpeg(np.full((48, 64, 3), 128, np.uint8))
"""A real (small) JPEG: the bridge checks an image's structure before it takes a frame."""


class Collector:
    """A node that records every message of the topics it is asked to watch."""

    def __init__(self, context: Context, executor: Executor) -> None:
        self.node = Node('collector', context=context)
        executor.add_node(self.node)
        self.messages: dict[str, list[Any]] = defaultdict(list)
        self._lock = threading.Lock()

    def watch(self, topic: str, msg_type: Any, latched: bool = False) -> list[Any]:
        """Start recording a topic; returns the (live) list of its messages."""
        def record(msg: Any) -> None:
            with self._lock:
                self.messages[topic].append(msg)
        self.node.create_subscription(msg_type, topic, record, LATCHED if latched else RECORD_SUB)
        return self.messages[topic]


@contextmanager
def running_bridge(context: Context, executor: Executor, port: int,
                   **overrides: Any) -> Iterator[PhoneBridgeNode]:
    """The bridge node on 127.0.0.1:port, spun with the executor in a background thread."""
    params = {f'bridge.{k}': v for k, v in
              {'host': '127.0.0.1', 'port': port, 'token': TOKEN, **overrides}.items()}
    node = PhoneBridgeNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])
    try:
        with spinning(executor, node):
            yield node
    finally:
        node.destroy_node()


def phone(port: int, device: str = 'pocket_left', token: str = TOKEN, **kwargs: Any,
          ) -> PhoneClient:
    """A reference client for the rig's bridge."""
    return PhoneClient(f'ws://127.0.0.1:{port}/v1', token, device, CAMERA, TCP_IN_CAMERA,
                       **kwargs)
