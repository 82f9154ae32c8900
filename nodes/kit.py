"""What several nodes need: device discovery, message classes by name, core logs on /rosout."""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from typing import Any

from rclpy.node import Node
from rclpy.timer import Timer

from robopocket_ros.wire import topics

CORE_LOGGER = 'robopocket_ros'
"""The root of the core's Python loggers."""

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


class RosLogHandler(logging.Handler):
    """Sends Python log records to a node's ROS logger (and so to /rosout)."""

    def __init__(self, node: Node) -> None:
        super().__init__()
        self._node = node

    def emit(self, record: logging.LogRecord) -> None:
        """Log the record at its level (ROS severities use Python's numbers)."""
        try:
            text = f'[{record.name}] {self.format(record)}'
            logger = self._node.get_logger()
            if record.levelno >= logging.CRITICAL:
                logger.fatal(text)
            elif record.levelno >= logging.ERROR:
                logger.error(text)
            elif record.levelno >= logging.WARNING:
                logger.warning(text)
            elif record.levelno >= logging.INFO:
                logger.info(text)
            else:
                logger.debug(text)
        except Exception:  # logging must never take the node down
            self.handleError(record)


@contextmanager
def core_logs_to(node: Node) -> Iterator[RosLogHandler]:
    """For the block, the core's logging (the ``robopocket_ros`` tree) goes to ``node``'s
    ROS logger, at the node's log level."""
    core = logging.getLogger(CORE_LOGGER)
    handler = RosLogHandler(node)
    level = int(node.get_logger().get_effective_level())
    previous = core.level
    core.setLevel(level if previous == logging.NOTSET else min(previous, level))
    core.addHandler(handler)
    try:
        yield handler
    finally:
        core.removeHandler(handler)
        core.setLevel(previous)
