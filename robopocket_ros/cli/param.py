"""``robopocket param``: a running node's parameters (``ros2 param`` without a ROS install)."""

from __future__ import annotations

import argparse

from robopocket_ros.cli.errors import UsageError

HELP = ("a running node's parameters: list, get, set, describe (what `ros2 param` does, "
        'through rclpy alone, in this shell\'s ROS_DOMAIN_ID)')
ACTIONS = ('list', 'get', 'set', 'describe')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket param``."""
    parser.add_argument('action', choices=ACTIONS,
                        help='list NODE | get NODE NAME | set NODE NAME VALUE | '
                             'describe NODE [NAME ...] (all its parameters when none)')
    parser.add_argument('node', metavar='NODE', help='the node, e.g. phone_bridge')
    parser.add_argument('names', nargs='*', metavar='NAME',
                        help='parameter names (set: NAME VALUE, the value read as YAML)')
    parser.add_argument('--timeout', type=float, default=10.0,
                        help='seconds to wait for the node (default %(default)s)')


def run(args: argparse.Namespace) -> int:
    """Ask the node; 0 on success, 1 when it refuses a set."""
    from robopocket_ros.nodes.kit import ros_tools

    node, names = args.node, list(args.names)
    if args.action == 'list':
        if names:
            raise UsageError('list takes no parameter names')
        for name in ros_tools.list_parameters(node, args.timeout):
            print(name)
        return 0
    if args.action == 'set':
        if len(names) != 2:
            raise UsageError('set takes NAME VALUE')
        ok, reason = ros_tools.set_parameter(node, names[0], names[1], args.timeout)
        print(f'set {names[0]}: ' + ('done' if ok else f'refused: {reason}'))
        return 0 if ok else 1
    if args.action == 'get':
        if not names:
            raise UsageError('get takes at least one NAME')
        for name, value in ros_tools.get_parameters(node, names, args.timeout).items():
            print(f'{name}: ' + ('(not declared)' if value is None else repr(value)))
        return 0
    names = names or ros_tools.list_parameters(node, args.timeout)
    for d in ros_tools.describe_parameters(node, names, args.timeout):
        print(f'{d.name} ({d.type}{", read-only" if d.read_only else ""})'
              + (f' [{d.constraints}]' if d.constraints else '')
              + (f': {d.description}' if d.description else ''))
    return 0
