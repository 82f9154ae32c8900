"""A device's frame topics subscribed and joined: the nodes' one frame intake.

Each message is decoded and fed to the device's :class:`FrameJoin` by the core's
:mod:`robopocket_ros.wire.intake` (the bag reader's too); a joined frame goes to
``on_frame``, a message that cannot be used is warned about (throttled) and goes to
``on_bad``.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Callable, Iterable
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.subscription import Subscription
from sensor_msgs.msg import CompressedImage, JointState

from robopocket_ros.domain.observation import TimedFrame
from robopocket_ros.nodes.kit.qos import STREAM_SUB
from robopocket_ros.wire import topics
from robopocket_ros.wire.errors import PartError
from robopocket_ros.wire.intake import PartKind, add_part, decode_part
from robopocket_ros.wire.join import FrameJoin

_TOPICS: dict[PartKind, tuple[str, type]] = {
    'tcp_pose': (topics.TCP_POSE, PoseStamped),
    'gripper': (topics.GRIPPER, JointState),
    'image': (topics.IMAGE, CompressedImage),
    'tracking': (topics.TRACKING, DiagnosticStatus),
}
WARN_PERIOD_S = 5.0


class FrameIntake:
    """Subscribes ``kinds`` of one device's frame topics (extras streams by
    :meth:`add_extras`) and joins them in ``join``.

    ``world_only`` refuses a tcp_pose outside ``world``; ``tracking_once_heard`` makes
    frames wait for their tracking from the device's first tracking status on; ``lock``
    is held while a part is joined and its frame handed on; ``on_dropped`` gets the stamps
    the join gave up incomplete.
    """

    def __init__(self, node: Node, device: str, join: FrameJoin,
                 on_frame: Callable[[TimedFrame], None], kinds: Iterable[PartKind], *,
                 world_only: bool = False, tracking_once_heard: bool = False,
                 lock: threading.Lock | None = None,
                 on_bad: Callable[[PartError], None] | None = None,
                 on_dropped: Callable[[list[int]], None] | None = None) -> None:
        self.device = device
        self.join = join
        self._node = node
        self._on_frame = on_frame
        self._world_only = world_only
        self._tracking_once_heard = tracking_once_heard
        self._lock: threading.Lock | contextlib.nullcontext[None] = (
            lock if lock is not None else contextlib.nullcontext())
        self._on_bad = on_bad
        self._on_dropped = on_dropped
        self.subscriptions: list[Subscription] = [
            self._subscribe(kind, topics.device_topic(device, _TOPICS[kind][0]),
                            _TOPICS[kind][1]) for kind in kinds]
        self.extras: dict[str, Subscription] = {}

    def add_extras(self, name: str) -> None:
        """Subscribe and join one extras stream of the device (once)."""
        if name not in self.extras:
            self.extras[name] = self._subscribe(
                'extras', topics.extras_topic(self.device, name), JointState, name)

    def _subscribe(self, kind: PartKind, topic: str, msg_type: type,
                   extras: str = '') -> Subscription:
        return self._node.create_subscription(
            msg_type, topic,
            functools.partial(self._on_message, kind, extras), STREAM_SUB)

    def _on_message(self, kind: PartKind, extras: str, msg: Any) -> None:
        try:
            part = decode_part(kind, msg, extras, world_only=self._world_only)
        except PartError as exc:
            what = f'extras {extras}' if extras else kind
            self._node.get_logger().warning(f'{self.device}: {what} ignored: {exc}',
                                            throttle_duration_sec=WARN_PERIOD_S)
            if self._on_bad is not None:
                self._on_bad(exc)
            return
        with self._lock:
            if kind == 'tracking' and self._tracking_once_heard:
                self.join.need_tracking = True
            frame = add_part(self.join, part)
            dropped = self.join.take_dropped()
            if dropped and self._on_dropped is not None:
                self._on_dropped(dropped)
            if frame is not None:
                self._on_frame(frame)
