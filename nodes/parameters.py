"""Typed node configuration: one dataclass per node, declared as ROS parameters.

A config dataclass lists each parameter with :func:`param` (default, description, range).
:func:`declare_config` declares them all with a ParameterDescriptor and returns the filled
dataclass; ``config/<node>.yaml`` holds the same defaults (a test keeps them equal).

Convention (test/test_parameters.py relies on it): each node module ``nodes/<name>.py``
defines ``NODE_NAME = '<name>'`` and its config dataclass ``<Something>Config``;
``config/<NODE_NAME>.yaml`` is a standard ROS params file
``<NODE_NAME>: {ros__parameters: {...}}`` holding exactly that dataclass's defaults.

Integers given for a float parameter (``rate_hz: 30`` in YAML, ``-p rate_hz:=30``, or
``[1, 2]`` for a ``list[float]``) are accepted as floats at start-up; rclpy alone would
reject them.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

T = TypeVar('T')

_ARRAY_TYPES: dict[Any, Parameter.Type] = {
    list[str]: Parameter.Type.STRING_ARRAY,
    list[float]: Parameter.Type.DOUBLE_ARRAY,
    list[int]: Parameter.Type.INTEGER_ARRAY,
    list[bool]: Parameter.Type.BOOL_ARRAY,
}


def param(
    default: Any,
    description: str,
    *,
    range: tuple[float, float] | None = None,
    read_only: bool = False,
) -> Any:
    """A dataclass field that becomes a ROS parameter with a descriptor."""
    metadata = {'description': description, 'range': range, 'read_only': read_only}
    if isinstance(default, list):
        frozen = tuple(default)
        return dataclasses.field(default_factory=lambda: list(frozen), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def descriptor_for(field: dataclasses.Field[Any], annotation: Any) -> ParameterDescriptor:
    """The ParameterDescriptor a config field declares: description, range, read-only."""
    descriptor = ParameterDescriptor(
        name=field.name,
        description=field.metadata.get('description', ''),
        read_only=bool(field.metadata.get('read_only', False)),
    )
    bounds = field.metadata.get('range')
    if bounds is not None:
        low, high = bounds
        if annotation is int:
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high))]
        else:
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high))
            ]
    return descriptor


def _widen_integer_override(node: Node, name: str, annotation: Any) -> None:
    """Turn an INTEGER (array) override of a float (list) parameter into DOUBLE before it is
    declared; other overrides are left for rclpy to check."""
    overrides: dict[str, Parameter] = node._parameter_overrides  # no public accessor
    given = overrides.get(name)
    if given is None:
        return
    if annotation is float and given.type_ == Parameter.Type.INTEGER:
        widened = Parameter(  # type: ignore[no-untyped-call]
            name, Parameter.Type.DOUBLE, float(given.value))
    elif annotation == list[float] and given.type_ == Parameter.Type.INTEGER_ARRAY:
        widened = Parameter(  # type: ignore[no-untyped-call]
            name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in given.value])
    else:
        return
    overrides[name] = widened


def declare_config(node: Node, config_type: type[T]) -> T:
    """Declare every field of ``config_type`` on ``node`` and return the values in effect."""
    if not dataclasses.is_dataclass(config_type):
        raise TypeError(f'{config_type!r} is not a dataclass')
    hints = typing.get_type_hints(config_type)
    values: dict[str, Any] = {}
    for field in dataclasses.fields(config_type):
        annotation = hints[field.name]
        default = (field.default if field.default is not dataclasses.MISSING
                   else field.default_factory())  # type: ignore[misc, operator]
        descriptor = descriptor_for(field, annotation)
        _widen_integer_override(node, field.name, annotation)
        if annotation in _ARRAY_TYPES and not default:
            # An empty list carries no element type: declare the type and fall back.
            node.declare_parameter(field.name, _ARRAY_TYPES[annotation], descriptor)
            try:
                value = node.get_parameter(field.name).value
            except ParameterUninitializedException:
                value = default
        else:
            value = node.declare_parameter(field.name, default, descriptor).value
        values[field.name] = list(value) if isinstance(value, (list, tuple)) else value
    return config_type(**values)


def config_defaults(config_type: type[Any]) -> dict[str, Any]:
    """The defaults of a config dataclass as a plain mapping (what config/<node>.yaml holds)."""
    return dataclasses.asdict(config_type())
