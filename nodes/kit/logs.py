"""The core's Python logging on a node's ROS logger (and so on /rosout)."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

from rclpy.node import Node

CORE_LOGGER = 'robopocket_ros'
"""The root of the core's Python loggers."""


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
