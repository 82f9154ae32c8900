"""``robopocket topics``: the topics on the ROS graph (``ros2 topic list -t`` without a ROS
install)."""

from __future__ import annotations

import argparse

HELP = ("the topics on the ROS graph with their types (what `ros2 topic list -t` does, in "
        "this shell's ROS_DOMAIN_ID)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket topics``."""
    parser.add_argument('--wait', type=float, default=2.0,
                        help='seconds of discovery before listing (default %(default)s)')


def run(args: argparse.Namespace) -> int:
    """Print one ``topic [type, ...]`` line per topic."""
    from robopocket_ros.nodes.kit import ros_tools

    found = ros_tools.topics(args.wait)
    for name, types in found:
        print(f'{name} [{", ".join(types)}]')
    print(f'{len(found)} topic(s)')
    return 0
