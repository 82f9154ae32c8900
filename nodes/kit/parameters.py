"""Typed node configuration: one dataclass per node, declared as ROS parameters.

A node's config dataclass lists its own fields with
:func:`robopocket_ros.util.config_meta.setting` (default, description, range) and may embed the
core's config dataclasses (``TrackingConfig``, ``OnlineConfig``...) as fields; those are
declared recursively under dotted names (``tracking.min_features``,
``feasibility.ik.damping``), with the descriptions and ranges of the core's field
metadata. :func:`declare_config` declares every field with a ParameterDescriptor and
returns the filled dataclass; the core dataclasses' ``__post_init__`` validates it.

Every parameter is read-only unless the node names it (or a prefix of it) in ``live`` and
passes ``apply``: a change of a live parameter is converted, validated by building the new
config, and handed to ``apply``; it is refused (with the reason) if either fails.

Convention (test/test_parameters.py relies on it): each node module ``nodes/<name>.py``
defines ``NODE_NAME = '<name>'`` and its config dataclass ``<Something>Config``;
``config/<NODE_NAME>.yaml`` is a standard ROS params file
``<NODE_NAME>: {ros__parameters: {...}}`` holding exactly that dataclass's defaults (nested
mappings there are the dotted names).

An override the node does not declare (a params file's or ``-p``'s name that is no field)
is refused: :func:`declare_config` raises :class:`UnknownParameterError` naming it and the
nearest declared name (``port`` → ``bridge.port``), and the node exits at start with that line.

Integers given for a float parameter (``rate_hz: 30`` in YAML, ``-p rate_hz:=30``, or
``[1, 2]`` for a ``list[float]``) are accepted as floats, at start-up and at run time.
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from collections.abc import Callable, Collection
from typing import Any, Literal, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from robopocket_ros.nodes.kit.errors import ParameterError, UnknownParameterError
from robopocket_ros.util.config_meta import DESCRIPTION, RANGE

T = TypeVar('T')

_ELEMENT_TYPES: dict[Any, Parameter.Type] = {
    str: Parameter.Type.STRING_ARRAY,
    float: Parameter.Type.DOUBLE_ARRAY,
    int: Parameter.Type.INTEGER_ARRAY,
    bool: Parameter.Type.BOOL_ARRAY,
}


ROS_OWN_PREFIXES = ('qos_overrides.',)
"""Overrides rclpy itself reads (publisher/subscription QoS), never declared by a config."""


def nearest_name(name: str, declared: Collection[str]) -> str | None:
    """The declared name a user most likely meant by ``name``: one ending in ``.<name>``
    (an old flat name now under a prefix), else the closest spelling."""
    moved = sorted((d for d in declared if d.endswith(f'.{name}')), key=len)
    if moved:
        return moved[0]
    close = difflib.get_close_matches(name, list(declared), n=1, cutoff=0.0)
    return close[0] if close else None


def refuse_unknown_overrides(node: Node, declared: Collection[str]) -> None:
    """Raise :class:`UnknownParameterError` if ``node`` was given an override (params file,
    ``-p``) of a parameter it has not declared; ``declared`` are the names to suggest."""
    # rclpy keeps the overrides meant for this node (by its name) and has no public getter.
    overrides = node._parameter_overrides
    unknown = sorted(name for name in overrides
                     if not node.has_parameter(name) and not name.startswith(ROS_OWN_PREFIXES))
    if unknown:
        hints = []
        for name in unknown:
            nearest = nearest_name(name, declared)
            hints.append(f"'{name}'" + (f" (nearest declared: '{nearest}')" if nearest else ''))
        raise UnknownParameterError(f'{node.get_name()}: unknown parameter '
                                    f"{', '.join(hints)}: not declared by this node")


@dataclasses.dataclass(frozen=True)
class Leaf:
    """One declared parameter: its dotted name, field type, field and default."""

    name: str
    annotation: Any
    field: dataclasses.Field[Any]
    default: Any


def leaves(config_type: type[Any], defaults: Any = None, prefix: str = '') -> list[Leaf]:
    """The parameters of a config dataclass, nested dataclasses flattened to dotted names."""
    if not dataclasses.is_dataclass(config_type):
        raise TypeError(f'{config_type!r} is not a dataclass')
    instance = defaults if defaults is not None else config_type()
    hints = typing.get_type_hints(config_type)
    found: list[Leaf] = []
    for field in dataclasses.fields(config_type):
        annotation = hints[field.name]
        value = getattr(instance, field.name)
        if dataclasses.is_dataclass(annotation):
            found += leaves(annotation, value, f'{prefix}{field.name}.')  # type: ignore[arg-type]
        else:
            _element_type(annotation, f'{prefix}{field.name}')  # fails early on odd types
            found.append(Leaf(f'{prefix}{field.name}', annotation, field, value))
    return found


def _scalar_type(annotation: Any) -> Any:
    """The type of a scalar field; a ``Literal`` of strings is a string."""
    if typing.get_origin(annotation) is Literal:
        kinds = {type(v) for v in typing.get_args(annotation)}
        return kinds.pop() if len(kinds) == 1 else None
    return annotation


def _element_type(annotation: Any, name: str) -> Any:
    """The element type of a list/tuple field, None for a scalar field."""
    origin = typing.get_origin(annotation)
    if origin in (list, tuple):
        args = {a for a in typing.get_args(annotation) if a is not Ellipsis}
        if len(args) == 1 and next(iter(args)) in _ELEMENT_TYPES:
            return next(iter(args))
    elif _scalar_type(annotation) in _ELEMENT_TYPES:
        return None
    raise ParameterError(f'{name}: a {annotation} field cannot be a ROS parameter')


def _convert_scalar(value: Any, kind: Any, name: str) -> Any:
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, kind) and (kind is bool or not isinstance(value, bool)):
        return value
    raise ParameterError(f'parameter {name} must be a {kind.__name__}, got {value!r}')


def convert(value: Any, annotation: Any, name: str) -> Any:
    """A parameter value as the field's type: ints widened to float, arrays to list/tuple."""
    element = _element_type(annotation, name)
    if element is None:
        return _convert_scalar(value, _scalar_type(annotation), name)
    if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
        raise ParameterError(f'parameter {name} must be a list of {element.__name__}, '
                             f'got {value!r}')
    items = [_convert_scalar(v, element, name) for v in value]
    return tuple(items) if typing.get_origin(annotation) is tuple else items


def ros_value(value: Any) -> Any:
    """A field value as a ROS parameter holds it (tuples become lists)."""
    return list(value) if isinstance(value, tuple) else value


def descriptor_for(leaf: Leaf, read_only: bool) -> ParameterDescriptor:
    """The ParameterDescriptor of one parameter: description, range, read-only."""
    description = leaf.field.metadata.get(DESCRIPTION, '')
    if not description:
        raise ParameterError(f'{leaf.name} has no description: declare the field with '
                             'robopocket_ros.util.config_meta.setting')
    descriptor = ParameterDescriptor(name=leaf.name, description=description,
                                     read_only=read_only)
    bounds = leaf.field.metadata.get(RANGE)
    if bounds is not None:
        low, high = bounds
        if leaf.annotation is int:
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high))]
        else:
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high))]
    return descriptor


def build(config_type: type[T], values: dict[str, Any], prefix: str = '') -> T:
    """The config dataclass from converted values by dotted name (``__post_init__`` checks)."""
    hints = typing.get_type_hints(config_type)
    kwargs: dict[str, Any] = {}
    for field in dataclasses.fields(config_type):  # type: ignore[arg-type]
        annotation = hints[field.name]
        name = f'{prefix}{field.name}'
        if dataclasses.is_dataclass(annotation):
            kwargs[field.name] = build(annotation, values, f'{name}.')  # type: ignore[arg-type]
        else:
            kwargs[field.name] = values[name]
    return config_type(**kwargs)


def is_live(name: str, live: Collection[str]) -> bool:
    """Whether ``name`` is one of ``live`` or lies under one of them (``tracking`` covers
    ``tracking.min_features``)."""
    return any(name == p or name.startswith(f'{p}.') for p in live)


def _declare(node: Node, leaf: Leaf, descriptor: ParameterDescriptor) -> Any:
    """Declare one parameter; returns its value in effect, converted to the field type.

    An override (params file, ``-p``) is read through a dynamically typed declaration, so
    that an integer can be accepted for a float, then the parameter is declared again with
    its static type and descriptor.
    """
    given = node.declare_parameter(leaf.name, None,
                                   ParameterDescriptor(dynamic_typing=True)).value
    node.undeclare_parameter(leaf.name)
    value = leaf.default if given is None else convert(given, leaf.annotation, leaf.name)
    element = _element_type(leaf.annotation, leaf.name)
    if element is not None and not value:
        # An empty list carries no element type: declare the type, keep the value unset.
        node.declare_parameter(leaf.name, _ELEMENT_TYPES[element], descriptor,
                               ignore_override=True)
    else:
        node.declare_parameter(leaf.name, ros_value(value), descriptor, ignore_override=True)
    return value


def declare_config(node: Node, config_type: type[T], *, live: Collection[str] = (),
                   apply: Callable[[T], None] | None = None) -> T:
    """Declare every field of ``config_type`` on ``node`` and return the values in effect.

    Parameters named by ``live`` (names or prefixes) stay writable: a change is converted,
    built into a new config (validated) and passed to ``apply``, which must put it in
    effect; every other parameter is read-only. An override of a name that is not declared
    raises :class:`UnknownParameterError`.
    """
    declared = leaves(config_type)
    unknown = [p for p in live if not any(is_live(leaf.name, [p]) for leaf in declared)]
    if unknown:
        raise ParameterError(f'live parameters {unknown} are not fields of '
                             f'{config_type.__name__}')
    if live and apply is None:
        raise TypeError('live parameters need an apply callback')
    by_name = {leaf.name: leaf for leaf in declared}
    values = {leaf.name: _declare(node, leaf, descriptor_for(leaf, not is_live(leaf.name, live)))
              for leaf in declared}
    refuse_unknown_overrides(node, [leaf.name for leaf in declared])
    config = build(config_type, values)
    if apply is None:
        return config

    def widen(parameters: list[Parameter]) -> list[Parameter]:
        """Integers for float parameters become doubles before rclpy checks the type."""
        out = []
        for p in parameters:
            leaf = by_name.get(p.name)
            if leaf is not None and is_live(p.name, live) and p.value is not None:
                try:
                    value = convert(p.value, leaf.annotation, p.name)
                except ParameterError:
                    pass  # rclpy refuses the wrong type with its own reason
                else:
                    p = Parameter(p.name, value=ros_value(value))  # type: ignore[no-untyped-call]
            out.append(p)
        return out

    def on_set(parameters: list[Parameter]) -> SetParametersResult:
        changed = {p.name: p.value for p in parameters if p.name in by_name}
        if not changed:
            return SetParametersResult(successful=True)
        try:
            updated = dict(values)
            for name, value in changed.items():
                updated[name] = convert(value, by_name[name].annotation, name)
            new = build(config_type, updated)
            apply(new)
        except Exception as exc:  # any refusal of the new config is the set's answer
            return SetParametersResult(successful=False, reason=str(exc))
        values.update(updated)
        return SetParametersResult(successful=True)

    node.add_pre_set_parameters_callback(widen)
    node.add_on_set_parameters_callback(on_set)
    return config


def flatten(nested: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    """A parameter file's nested mapping as the dotted names ROS declares."""
    out: dict[str, Any] = {}
    for key, value in nested.items():
        if isinstance(value, dict):
            out.update(flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


def config_defaults(config_type: type[Any]) -> dict[str, Any]:
    """The defaults of a config dataclass by dotted parameter name, as ROS holds them (what
    config/<node>.yaml holds, nested)."""
    return {leaf.name: ros_value(leaf.default) for leaf in leaves(config_type)}
