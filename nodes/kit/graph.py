"""The ROS graph as the nodes see it: per-device topics, message classes by name."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Collection, Iterable
from typing import Any

from rclpy.node import Node
from rclpy.timer import Timer

from robopocket_ros.wire import topics

NewTopic = Callable[[str, list[str]], bool]
"""``(topic, types)`` of a topic new to the graph; returns whether it was handled (False: it
is offered again at the next look)."""
DeviceTopic = Callable[[str, str, str, list[str]], bool]
"""``(device, name, topic, types)`` of a new ``/<device>/<name>`` topic; returns whether
it was handled."""


class GraphWatch:
    """The topics new to a node's ROS graph, the one discovery of the nodes.

    Each :meth:`look` offers ``on_new`` every topic of the graph not handled yet, until
    ``enough()`` says the pass has done enough (the rest at the next look). A topic that
    leaves the graph, or that :meth:`forget` names, is new again.
    """

    def __init__(self, node: Node, on_new: NewTopic,
                 enough: Callable[[], bool] | None = None) -> None:
        self.known: set[str] = set()
        """Handled topics (a caller may mark one handled without it being offered)."""
        self._node = node
        self._on_new = on_new
        self._enough = enough

    def look(self) -> None:
        """One pass over the graph."""
        graph = self._node.get_topic_names_and_types()
        self.known.intersection_update(topic for topic, _ in graph)   # gone: new if back
        for topic, types in graph:
            if self._enough is not None and self._enough():
                break
            if topic not in self.known and self._on_new(topic, list(types)):
                self.known.add(topic)

    def forget(self, topics: Iterable[str]) -> None:
        """Offer these topics again at the next look."""
        self.known.difference_update(topics)


def watch_devices(node: Node, period_s: float, on_topic: DeviceTopic,
                  only: Collection[str] = ()) -> Timer:
    """Look at the ROS graph now and every ``period_s`` for new per-device topics.

    ``on_topic`` is offered every new ``/<device>/<name>`` topic (of the ``only`` devices,
    if given) until it says it handled it. Returns the timer.
    """
    wanted = frozenset(only)

    def on_new(topic: str, types: list[str]) -> bool:
        split = topics.split_device_topic(topic)
        if split is None or (wanted and split[0] not in wanted):
            return True
        return on_topic(split[0], split[1], topic, types)

    watch = GraphWatch(node, on_new)
    timer = node.create_timer(period_s, watch.look)
    watch.look()
    return timer


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``."""
    package, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)
