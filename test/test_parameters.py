"""nodes/parameters.py on real rclpy Nodes, and config/<node>.yaml == each node's defaults.

Node modules follow the convention in nodes/parameters.py: ``NODE_NAME`` and one
``<Something>Config`` dataclass per module.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
import yaml
from rcl_interfaces.msg import ParameterType
from rclpy.context import Context
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

import nodes
from nodes.parameters import config_defaults, declare_config, param

ROOT = Path(__file__).resolve().parent.parent
HELPER_MODULES = {'parameters', 'qos', 'runner'}


@dataclasses.dataclass
class DemoConfig:
    rate_hz: float = param(30.0, 'How often to publish, in hertz', range=(1.0, 120.0))
    depth: int = param(10, 'Queue depth', range=(1, 100))
    device: str = param('pocket', 'Device name', read_only=True)
    enabled: bool = param(True, 'Whether to publish at all')
    extras: list[str] = param([], 'Extras streams to record')
    gains: list[float] = param([0.5, 1.5], 'Controller gains')


def _node(context: Context, *args: str, name: str = 'demo') -> Node:
    return Node(name, context=context, cli_args=['--ros-args', *args] if args else None)


def _write_params(path: Path, node_name: str, values: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump({node_name: {'ros__parameters': values}}))
    return path


def test_defaults_apply_without_overrides(ros_context: Context) -> None:
    assert declare_config(_node(ros_context), DemoConfig) == DemoConfig()


def test_descriptors_carry_description_ranges_and_read_only(ros_context: Context) -> None:
    node = _node(ros_context)
    declare_config(node, DemoConfig)
    rate, depth, device = node.describe_parameters(['rate_hz', 'depth', 'device'])
    assert rate.description == 'How often to publish, in hertz'
    assert (rate.floating_point_range[0].from_value,
            rate.floating_point_range[0].to_value) == (1.0, 120.0)
    assert (depth.integer_range[0].from_value, depth.integer_range[0].to_value) == (1, 100)
    assert list(rate.integer_range) == [] and list(depth.floating_point_range) == []
    assert device.read_only and not rate.read_only


def test_params_file_and_cli_overrides_apply(ros_context: Context, tmp_path: Path) -> None:
    params = _write_params(tmp_path / 'demo.yaml', 'demo',
                           {'rate_hz': 60.0, 'extras': ['force', 'touch'], 'enabled': False})
    node = _node(ros_context, '--params-file', str(params), '-p', 'depth:=20')
    assert declare_config(node, DemoConfig) == DemoConfig(
        rate_hz=60.0, depth=20, enabled=False, extras=['force', 'touch'])


def test_integers_are_accepted_for_float_parameters(ros_context: Context,
                                                    tmp_path: Path) -> None:
    params = _write_params(tmp_path / 'demo.yaml', 'demo', {'rate_hz': 15, 'gains': [1, 2]})
    config = declare_config(_node(ros_context, '--params-file', str(params)), DemoConfig)
    assert (config.rate_hz, config.gains) == (15.0, [1.0, 2.0])
    assert isinstance(config.rate_hz, float) and all(isinstance(g, float) for g in config.gains)


def test_empty_list_default_is_declared_with_its_element_type(ros_context: Context) -> None:
    node = _node(ros_context)
    assert declare_config(node, DemoConfig).extras == []
    assert node.describe_parameter('extras').type == ParameterType.PARAMETER_STRING_ARRAY
    result = node.set_parameters([Parameter('extras', Parameter.Type.STRING_ARRAY, ['a'])])
    assert result[0].successful


def test_out_of_range_override_is_refused_at_start(ros_context: Context) -> None:
    with pytest.raises(InvalidParameterValueException, match='out of range'):
        declare_config(_node(ros_context, '-p', 'rate_hz:=500.0'), DemoConfig)


def test_out_of_range_and_read_only_changes_are_refused_at_run_time(
    ros_context: Context,
) -> None:
    node = _node(ros_context)
    declare_config(node, DemoConfig)
    too_fast, renamed = node.set_parameters([Parameter('rate_hz', value=500.0),
                                             Parameter('device', value='other')])
    assert not too_fast.successful and not renamed.successful
    assert node.get_parameter('rate_hz').value == 30.0
    assert node.get_parameter('device').value == 'pocket'


def test_declare_config_rejects_a_non_dataclass(ros_context: Context) -> None:
    with pytest.raises(TypeError, match='is not a dataclass'):
        declare_config(_node(ros_context), dict)


# config/<node>.yaml == defaults ---------------------------------------------------------

def yaml_mismatches(node_name: str, config_type: type[Any], path: Path) -> list[str]:
    """What differs between a params file and a config dataclass's defaults."""
    if not path.is_file():
        return [f'{path} is missing']
    data = yaml.safe_load(path.read_text()) or {}
    if set(data) != {node_name} or 'ros__parameters' not in (data[node_name] or {}):
        return [f'{path} must hold only {node_name}: ros__parameters: ..., got {sorted(data)}']
    values = data[node_name]['ros__parameters']
    defaults = config_defaults(config_type)
    problems = [f'{key}: missing' for key in defaults if key not in values]
    problems += [f'{key}: not a field of {config_type.__name__}' for key in values
                 if key not in defaults]
    for key in defaults.keys() & values.keys():
        a, b = values[key], defaults[key]
        if a != b or isinstance(a, bool) != isinstance(b, bool):
            problems.append(f'{key}: yaml {a!r} != default {b!r}')
    return sorted(problems)


def node_modules() -> list[ModuleType]:
    """Every module in nodes/ other than the shared helpers."""
    return [importlib.import_module(f'nodes.{info.name}')
            for info in pkgutil.iter_modules(nodes.__path__)
            if info.name not in HELPER_MODULES]


def config_type_of(module: ModuleType) -> type[Any]:
    """The one ``*Config`` dataclass a node module defines."""
    found = [obj for name, obj in vars(module).items()
             if name.endswith('Config') and inspect.isclass(obj)
             and dataclasses.is_dataclass(obj) and obj.__module__ == module.__name__]
    assert len(found) == 1, f'{module.__name__} must define one *Config dataclass: {found}'
    return found[0]


def defines_a_node(module: ModuleType) -> bool:
    return any(inspect.isclass(obj) and issubclass(obj, Node) and obj.__module__ ==
               module.__name__ for obj in vars(module).values())


def test_yaml_check_accepts_a_matching_file(tmp_path: Path) -> None:
    path = _write_params(tmp_path / 'demo.yaml', 'demo', config_defaults(DemoConfig))
    assert yaml_mismatches('demo', DemoConfig, path) == []


def test_yaml_check_reports_missing_unknown_and_changed_values(tmp_path: Path) -> None:
    values = config_defaults(DemoConfig)
    del values['depth']
    values.update(rate_hz=31.0, enabled=1, colour='red')
    path = _write_params(tmp_path / 'demo.yaml', 'demo', values)
    assert yaml_mismatches('demo', DemoConfig, path) == [
        'colour: not a field of DemoConfig', 'depth: missing',
        'enabled: yaml 1 != default True', 'rate_hz: yaml 31.0 != default 30.0']
    other = _write_params(tmp_path / 'other.yaml', 'validator', config_defaults(DemoConfig))
    assert yaml_mismatches('demo', DemoConfig, other) == [
        f"{other} must hold only demo: ros__parameters: ..., got ['validator']"]


def test_every_node_module_names_itself_and_its_config() -> None:
    for module in node_modules():
        if defines_a_node(module):
            short = module.__name__.rsplit('.', 1)[1]
            assert getattr(module, 'NODE_NAME', None) == short, (
                f"{module.__name__} defines a Node: it needs NODE_NAME = '{short}'")
            config_type_of(module)


def test_every_node_yaml_equals_its_config_defaults() -> None:
    problems = {}
    for module in node_modules():
        if hasattr(module, 'NODE_NAME'):
            found = yaml_mismatches(module.NODE_NAME, config_type_of(module),
                                    ROOT / 'config' / f'{module.NODE_NAME}.yaml')
            if found:
                problems[module.NODE_NAME] = found
    assert problems == {}


def test_every_node_params_file_loads_on_a_real_node(ros_context: Context,
                                                     tmp_path: Path) -> None:
    checked = [(module.NODE_NAME, config_type_of(module), ROOT / 'config' /
                f'{module.NODE_NAME}.yaml')
               for module in node_modules() if hasattr(module, 'NODE_NAME')]
    # The mechanism itself, so that this test proves something before any node exists.
    checked.append(('demo', DemoConfig, _write_params(tmp_path / 'demo.yaml', 'demo',
                                                      config_defaults(DemoConfig))))
    for node_name, config_type, path in checked:
        node = _node(ros_context, '--params-file', str(path), name=node_name)
        assert declare_config(node, config_type) == config_type(), node_name
        node.destroy_node()
