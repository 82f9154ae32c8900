"""The Jazzy main() pattern, shared by every node."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import ExitStack

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.utilities import try_shutdown

from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.nodes.kit.errors import UnknownParameterError
from robopocket_ros.nodes.kit.logs import core_logs_to


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> None:
    """Init rclpy, build the node, spin it until Ctrl-C or shutdown, then clean up.

    From when the node exists until it is destroyed, the core's Python logging goes to the
    node's ROS logger (/rosout). An override the node does not declare, or a setting the
    node cannot use at start (a token file it cannot read, a port it cannot bind), ends the
    program at start with one line on stderr (exit status 1).
    """
    rclpy.init(args=args)
    with ExitStack() as logs:
        node = None
        try:
            try:
                node = factory()
            except RobopocketError as exc:
                raise SystemExit(f'error: {exc}') from None
            logs.enter_context(core_logs_to(node))
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except UnknownParameterError as exc:
            raise SystemExit(f'error: {exc}') from None
        finally:
            if node is not None:
                node.destroy_node()
            try_shutdown()
