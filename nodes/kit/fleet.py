"""The phone bridge's fleet dashboard feed: the global topics the board needs, and its tick.

Per-device inputs (verdicts, foresight, acks, episode events) come from the bridge node's
own relays; this module subscribes to what no relay hears: ``/dataset/episodes``,
``/dataset/status`` and ``/trainer/status``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from std_msgs.msg import String

from robopocket_ros.bridge.session import SessionView
from robopocket_ros.dashboard import FleetBoard
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.events import json_from_msg
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED
from robopocket_ros.wire import topics


class FleetFeed:
    """Feeds ``board`` from the global topics and ticks it once a period."""

    def __init__(self, node: Node, board: FleetBoard,
                 sessions: Callable[[], list[SessionView]]) -> None:
        self._node = node
        self.board = board
        self._sessions = sessions
        node.create_subscription(String, topics.DATASET_EPISODES, self._json(
            lambda data: board.on_announced(data, time.time_ns())), EVENTS)
        node.create_subscription(String, topics.DATASET_STATUS,
                                 self._json(board.on_dataset), LATCHED)
        node.create_subscription(String, topics.TRAINER_STATUS,
                                 self._json(board.on_trainer), EVENTS)
        node.create_timer(board.period_s, self._tick)

    def _json(self, take: Callable[[dict[str, Any]], None]) -> Callable[[String], None]:
        def callback(msg: String) -> None:
            try:
                data = json_from_msg(msg)
            except AdapterError as exc:
                self._node.get_logger().warning(f'dashboard: ignoring a message: {exc}',
                                                throttle_duration_sec=10.0)
                return
            if isinstance(data, dict):
                take(data)
        return callback

    def _tick(self) -> None:
        self.board.tick(self._sessions(), time.time_ns())
