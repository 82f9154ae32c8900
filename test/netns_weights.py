"""Weights across hosts: publish one checkpoint on ``/model/checkpoint`` as the trainer does
(reliable, transient local), or wait for it, as its own process in a host's namespace.

    python test/netns_weights.py send VERSION       # publishes, spins until SIGINT
    python test/netns_weights.py receive TIMEOUT_S  # one JSON line, then exits

``send`` prints ``{"version", "bytes", "sha256", "published_at"}`` once published;
``receive`` prints ``{"bytes", "sha256", "subscribed_at", "received_at"}`` (no torch
import: the sha256 says it is the checkpoint sent; times: time.time(), one clock for every
namespace of the machine).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from typing import Any

import rclpy
from rclpy.node import Node
from std_msgs.msg import UInt8MultiArray

from robopocket_ros.msg_adapters.model import checkpoint_from_msg, checkpoint_to_msg
from robopocket_ros.nodes.kit.qos import LATCHED
from robopocket_ros.wire import topics


def checkpoint_bytes(version: str) -> bytes:
    """A freshly initialised checkpoint of the default image policy (tens of MB)."""
    from policy_helpers import tiny_image_normalizer, tiny_model

    from robopocket_ros.policy import PolicyConfig
    from robopocket_ros.policy.checkpoint import Checkpoint

    config = PolicyConfig()
    return Checkpoint(config, tiny_image_normalizer(), dict(tiny_model(config).state_dict()),
                      version).to_bytes(include_training=False)


def _say(answer: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(answer) + '\n')
    sys.stdout.flush()


def send(node: Node, version: str) -> None:
    """Publish once, latched; keep the publisher alive until interrupted."""
    data = checkpoint_bytes(version)
    pub = node.create_publisher(UInt8MultiArray, topics.MODEL_CHECKPOINT, LATCHED)
    msg = checkpoint_to_msg(data)
    published_at = time.time()
    pub.publish(msg)
    _say({'version': version, 'bytes': len(data), 'sha256': hashlib.sha256(data).hexdigest(),
          'published_at': published_at})
    rclpy.spin(node)


def receive(node: Node, timeout_s: float) -> None:
    """Wait for the latched checkpoint; print what came."""
    got: list[tuple[float, bytes]] = []
    node.create_subscription(
        UInt8MultiArray, topics.MODEL_CHECKPOINT,
        lambda m: got.append((time.time(), checkpoint_from_msg(m))), LATCHED)
    subscribed_at = time.time()
    while not got and time.time() - subscribed_at < timeout_s:
        rclpy.spin_once(node, timeout_sec=0.05)
    if not got:
        _say({'error': f'no checkpoint within {timeout_s} s'})
        return
    received_at, data = got[0]
    _say({'bytes': len(data), 'sha256': hashlib.sha256(data).hexdigest(),
          'subscribed_at': subscribed_at, 'received_at': received_at})


def main(argv: list[str]) -> None:
    """Run ``send`` or ``receive``."""
    rclpy.init()
    node = Node(f'weights_{argv[0]}')
    try:
        if argv[0] == 'send':
            send(node, argv[1])
        else:
            receive(node, float(argv[1]))
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main(sys.argv[1:])
