"""Live ``/tf`` and ``/tf_static`` where tf2_msgs imports (a full ROS 2 install).

PyPI's ROS has no tf2_msgs: there :func:`live_tf` logs once that live TF is off and returns
None (the episode bags carry ``/tf`` and ``/tf_static`` either way,
robopocket_ros/dataset/recording/tf.py).
"""

from __future__ import annotations

import threading
from typing import Any

from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.node import Node

from robopocket_ros.msg_adapters.transform import pose_to_transform_msg
from robopocket_ros.nodes.kit.qos import LATCHED, STREAM_PUB
from robopocket_ros.wire import topics


class LiveTf:
    """Publishes ``/tf`` (STREAM_PUB) and ``/tf_static`` (LATCHED) with ``TFMessage``.

    ``/tf_static`` is one latched topic for every device, so each message carries all the
    static transforms published so far (a late joiner gets them all). Thread-safe.
    """

    def __init__(self, node: Node, tf_message: Any) -> None:
        self._message = tf_message
        self._tf = node.create_publisher(tf_message, topics.TF, STREAM_PUB)
        self._tf_static = node.create_publisher(tf_message, topics.TF_STATIC, LATCHED)
        self._static: dict[str, TransformStamped] = {}      # by child frame
        self._lock = threading.Lock()

    def pose(self, msg: PoseStamped, child: str) -> None:
        """``/tf``: ``msg.header.frame_id → child`` at the pose's stamp."""
        self._tf.publish(self._message(transforms=[pose_to_transform_msg(msg, child)]))

    def static(self, transform: TransformStamped) -> None:
        """``/tf_static``: add or replace one transform (by child frame), publish them all."""
        with self._lock:
            self._static[transform.child_frame_id] = transform
            self._tf_static.publish(self._message(transforms=list(self._static.values())))


def live_tf(node: Node) -> LiveTf | None:
    """The node's live TF publishers, or None (logged once) where tf2_msgs is missing."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError as exc:
        node.get_logger().info(f'live TF is off: tf2_msgs does not import ({exc}; PyPI\'s ROS '
                               'has none); the episode bags still carry /tf and /tf_static')
        return None
    return LiveTf(node, TFMessage)
