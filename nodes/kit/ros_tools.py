"""What a lab reaches for ``ros2 topic list`` and ``ros2 param`` for, without a ROS install:
the graph's topics and a running node's parameter services, through rclpy alone.

Each call makes a short-lived node (in its own Context) in the caller's DDS domain, waits
for discovery or for the remote node's services, asks, and shuts its Context down.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import get_parameter_value, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.task import Future

from robopocket_ros.nodes.kit.errors import GraphQueryError

T = TypeVar('T')

TYPE_NAMES = {value: name.removeprefix('PARAMETER_').lower()
              for name, value in vars(ParameterType).items()
              if name.startswith('PARAMETER_') and isinstance(value, int)}
"""``ParameterType`` constants by value: 'bool', 'integer', 'double', 'string', …"""


@dataclass(frozen=True)
class Description:
    """One parameter's descriptor, as ``ros2 param describe`` prints it."""

    name: str
    type: str
    description: str
    read_only: bool
    constraints: str


@contextmanager
def _probe_node() -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    context = Context()
    rclpy.init(context=context, args=[])
    try:
        node = Node(f'robopocket_cli_{os.getpid()}', context=context,
                    start_parameter_services=False)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            yield node, executor
        finally:
            executor.shutdown()
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def _wait(executor: SingleThreadedExecutor, future: Future, timeout_s: float,
          what: str) -> Any:
    executor.spin_until_future_complete(future, timeout_sec=timeout_s)
    if not future.done():
        raise GraphQueryError(f'{what}: no answer within {timeout_s:g} s')
    if future.exception() is not None:
        raise GraphQueryError(f'{what}: {future.exception()}')
    return future.result()


def topics(wait_s: float = 2.0) -> list[tuple[str, list[str]]]:
    """Every topic of the graph with its types, after ``wait_s`` of discovery."""
    with _probe_node() as (node, executor):
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        return sorted((name, list(types)) for name, types in node.get_topic_names_and_types())


def _with_client(remote: str, timeout_s: float,
                 ask: Callable[[AsyncParameterClient, SingleThreadedExecutor], T]) -> T:
    with _probe_node() as (node, executor):
        client = AsyncParameterClient(node, remote)
        deadline = time.monotonic() + timeout_s
        while not client.services_are_ready():
            if time.monotonic() > deadline:
                raise GraphQueryError(f'node {remote!r} not found (its parameter services did '
                                   f'not appear within {timeout_s:g} s; same ROS_DOMAIN_ID?)')
            executor.spin_once(timeout_sec=0.1)
        return ask(client, executor)


def list_parameters(remote: str, timeout_s: float = 10.0) -> list[str]:
    """The parameter names of node ``remote`` (``/name`` or ``name``), sorted."""
    def ask(client: AsyncParameterClient, executor: SingleThreadedExecutor) -> list[str]:
        result = _wait(executor, client.list_parameters(), timeout_s, f'{remote} list')
        return sorted(result.result.names)
    return _with_client(remote, timeout_s, ask)


def get_parameters(remote: str, names: list[str], timeout_s: float = 10.0
                   ) -> dict[str, Any]:
    """The values of ``names`` on ``remote`` (None: not declared or not set)."""
    def ask(client: AsyncParameterClient, executor: SingleThreadedExecutor
            ) -> dict[str, Any]:
        values: dict[str, Any] = {}
        for name in names:       # one at a time: an undeclared name empties a whole answer
            result = _wait(executor, client.get_parameters([name]), timeout_s,
                           f'{remote} get')
            value = result.values[0] if result.values else None
            values[name] = (None if value is None or value.type ==
                            ParameterType.PARAMETER_NOT_SET else parameter_value_to_python(value))
        return values
    return _with_client(remote, timeout_s, ask)


def set_parameter(remote: str, name: str, text: str, timeout_s: float = 10.0
                  ) -> tuple[bool, str]:
    """Set ``name`` on ``remote`` to ``text`` read as YAML (as ``ros2 param set`` does);
    returns whether the node took it and its reason."""
    from rcl_interfaces.msg import Parameter as ParameterMsg

    def ask(client: AsyncParameterClient, executor: SingleThreadedExecutor
            ) -> tuple[bool, str]:
        msg = ParameterMsg(name=name, value=get_parameter_value(text))
        result = _wait(executor, client.set_parameters([msg]), timeout_s, f'{remote} set')
        outcome = result.results[0]
        return bool(outcome.successful), str(outcome.reason)
    return _with_client(remote, timeout_s, ask)


def describe_parameters(remote: str, names: list[str], timeout_s: float = 10.0
                        ) -> list[Description]:
    """The descriptors of ``names`` on ``remote``."""
    def ask(client: AsyncParameterClient, executor: SingleThreadedExecutor
            ) -> list[Description]:
        result = _wait(executor, client.describe_parameters(names), timeout_s,
                       f'{remote} describe')
        return [_description(d) for d in result.descriptors]
    return _with_client(remote, timeout_s, ask)


def _description(d: ParameterDescriptor) -> Description:
    ranges = [f'{r.from_value} … {r.to_value}' + (f' step {r.step}' if r.step else '')
              for r in (*d.integer_range, *d.floating_point_range)]
    if d.additional_constraints:
        ranges.append(d.additional_constraints)
    return Description(d.name, TYPE_NAMES.get(d.type, str(d.type)), d.description,
                       bool(d.read_only), '; '.join(ranges))
