"""The ROS graph as the nodes see it: per-device topics, message classes by name."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Collection
from typing import Any

from rclpy.node import Node
from rclpy.timer import Timer

from robopocket_ros.wire import topics

TopicCallback = Callable[[str, str, str, list[str]], None]
"""``(device, name, topic, types)`` of one ``/<device>/<name>`` topic in the graph."""


def watch_devices(node: Node, period_s: float, on_topic: TopicCallback,
                  only: Collection[str] = ()) -> Timer:
    """Look at the ROS graph now and every ``period_s`` for per-device topics.

    ``on_topic`` is called for every ``/<device>/<name>`` topic found at each look (of the
    ``only`` devices, if given); it decides what is new. Returns the timer.
    """
    wanted = frozenset(only)

    def look() -> None:
        for topic, types in node.get_topic_names_and_types():
            split = topics.split_device_topic(topic)
            if split is not None and (not wanted or split[0] in wanted):
                on_topic(split[0], split[1], topic, types)

    timer = node.create_timer(period_s, look)
    look()
    return timer


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``."""
    package, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)
