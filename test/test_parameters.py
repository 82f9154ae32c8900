"""nodes/kit/parameters.py on real rclpy Nodes, config/<node>.yaml == each node's defaults, and
the live parameters of each node changing what it does.

Node modules follow the convention in nodes/kit/parameters.py: ``NODE_NAME`` and one
``<Something>Config`` dataclass per module.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any, Literal

import pytest
import yaml
from conftest import spin_until, wait_until
from rcl_interfaces.msg import ParameterType
from rclpy.context import Context
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

import robopocket_ros.nodes
from robopocket_ros.nodes.kit.errors import ParameterError, UnknownParameterError
from robopocket_ros.nodes.kit.parameters import config_defaults, declare_config, flatten, leaves
from robopocket_ros.util.config_meta import DESCRIPTION, setting

ROOT = Path(__file__).resolve().parent.parent
def _positive(value: float, name: str) -> None:
    if not value > 0:
        raise ValueError(f'{name} must be > 0, got {value}')


@dataclasses.dataclass(frozen=True)
class Limits:
    """A core-style config: settings with metadata, checked in __post_init__."""

    speed: float = setting(2.5, 'Speed limit (m/s)', range=(0.0, 100.0))
    centre: tuple[float, float, float] = setting((0.0, 0.0, 0.5), 'Centre [x, y, z] (m)')
    mode: Literal['fast', 'slow'] = setting('fast', 'fast or slow')

    def __post_init__(self) -> None:
        _positive(self.speed, 'speed')


@dataclasses.dataclass
class DemoConfig:
    rate_hz: float = setting(30.0, 'How often to publish, in hertz', range=(1.0, 120.0))
    depth: int = setting(10, 'Queue depth', range=(1, 100))
    device: str = setting('pocket', 'Device name')
    enabled: bool = setting(True, 'Whether to publish at all')
    extras: list[str] = setting([], 'Extras streams to record')
    gains: list[float] = setting([0.5, 1.5], 'Controller gains')
    limits: Limits = dataclasses.field(default_factory=lambda: Limits(speed=3.0))


def _node(context: Context, *args: str, name: str = 'demo') -> Node:
    return Node(name, context=context, cli_args=['--ros-args', *args] if args else None)


def _write_params(path: Path, node_name: str, values: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump({node_name: {'ros__parameters': values}}))
    return path


def _nested(flat: dict[str, Any]) -> dict[str, Any]:
    """Dotted names as the nested mapping a params file holds."""
    out: dict[str, Any] = {}
    for name, value in flat.items():
        *groups, key = name.split('.')
        level = out
        for group in groups:
            level = level.setdefault(group, {})
        level[key] = value
    return out


def test_defaults_apply_without_overrides(ros_context: Context) -> None:
    assert declare_config(_node(ros_context), DemoConfig) == DemoConfig()


def test_descriptors_carry_description_ranges_and_read_only(ros_context: Context) -> None:
    node = _node(ros_context)
    declare_config(node, DemoConfig, live={'rate_hz'}, apply=lambda config: None)
    rate, depth, device = node.describe_parameters(['rate_hz', 'depth', 'device'])
    assert rate.description == 'How often to publish, in hertz'
    assert (rate.floating_point_range[0].from_value,
            rate.floating_point_range[0].to_value) == (1.0, 120.0)
    assert (depth.integer_range[0].from_value, depth.integer_range[0].to_value) == (1, 100)
    assert list(rate.integer_range) == [] and list(depth.floating_point_range) == []
    assert device.read_only and depth.read_only and not rate.read_only


def test_an_embedded_config_is_declared_under_dotted_names(ros_context: Context,
                                                           tmp_path: Path) -> None:
    params = _write_params(tmp_path / 'demo.yaml', 'demo',
                           {'limits': {'speed': 4, 'centre': [1, 2, 3], 'mode': 'slow'}})
    node = _node(ros_context, '--params-file', str(params))
    config = declare_config(node, DemoConfig)
    assert config.limits == Limits(speed=4.0, centre=(1.0, 2.0, 3.0), mode='slow')
    speed = node.describe_parameter('limits.speed')
    assert speed.description == 'Speed limit (m/s)' and speed.read_only
    assert speed.type == ParameterType.PARAMETER_DOUBLE
    assert list(node.get_parameter('limits.centre').value) == [1.0, 2.0, 3.0]


def test_the_embedding_default_is_the_parameter_default(ros_context: Context) -> None:
    assert declare_config(_node(ros_context), DemoConfig).limits.speed == 3.0
    assert config_defaults(DemoConfig)['limits.speed'] == 3.0


def test_the_core_validation_refuses_a_bad_config_at_start(ros_context: Context) -> None:
    with pytest.raises(ValueError, match='speed must be > 0'):
        declare_config(_node(ros_context, '-p', 'limits.speed:=0.0'), DemoConfig)


def test_a_value_of_the_wrong_type_is_refused_at_start_with_its_name(
        ros_context: Context) -> None:
    with pytest.raises(ParameterError, match='parameter depth must be a int'):
        declare_config(_node(ros_context, '-p', 'depth:=deep'), DemoConfig)


def test_a_field_without_a_description_cannot_be_declared(ros_context: Context) -> None:
    @dataclasses.dataclass
    class Bare:
        depth: int = 3

    with pytest.raises(ParameterError, match='depth has no description'):
        declare_config(_node(ros_context), Bare)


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
    assert declare_config(node, DemoConfig, live={'extras'},
                          apply=lambda config: None).extras == []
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
    declare_config(node, DemoConfig, live={'rate_hz'}, apply=lambda config: None)
    too_fast, renamed = node.set_parameters([Parameter('rate_hz', value=500.0),
                                             Parameter('device', value='other')])
    assert not too_fast.successful and not renamed.successful
    assert 'read-only' in renamed.reason and 'device' in renamed.reason
    assert node.get_parameter('rate_hz').value == 30.0
    assert node.get_parameter('device').value == 'pocket'


def test_a_live_change_is_built_validated_and_applied(ros_context: Context) -> None:
    node = _node(ros_context)
    applied: list[DemoConfig] = []
    declare_config(node, DemoConfig, live={'rate_hz', 'limits'}, apply=applied.append)
    faster, bad, slower = node.set_parameters([
        Parameter('rate_hz', value=60),  # an integer for a float parameter
        Parameter('limits.speed', value=0.0), Parameter('limits.speed', value=1.0)])
    assert faster.successful and slower.successful
    assert not bad.successful and 'speed must be > 0' in bad.reason
    assert [(c.rate_hz, c.limits.speed) for c in applied] == [(60.0, 3.0), (60.0, 1.0)]
    assert node.get_parameter('rate_hz').value == 60.0
    assert node.get_parameter('limits.speed').value == 1.0


def test_a_change_that_apply_refuses_is_not_set(ros_context: Context) -> None:
    def refuse(config: DemoConfig) -> None:
        raise ValueError('cannot go that fast now')

    node = _node(ros_context)
    declare_config(node, DemoConfig, live={'rate_hz'}, apply=refuse)
    result = node.set_parameters([Parameter('rate_hz', value=60.0)])[0]
    assert not result.successful and result.reason == 'cannot go that fast now'
    assert node.get_parameter('rate_hz').value == 30.0


def test_live_names_must_exist_and_need_apply(ros_context: Context) -> None:
    with pytest.raises(ParameterError, match='not fields of DemoConfig'):
        declare_config(_node(ros_context), DemoConfig, live={'colour'},
                       apply=lambda config: None)
    with pytest.raises(TypeError, match='need an apply callback'):
        declare_config(_node(ros_context, name='other'), DemoConfig, live={'rate_hz'})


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
    values = flatten(data[node_name]['ros__parameters'])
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
    """Every module in nodes/: each is a node's program (the shared helpers are nodes/kit/)."""
    return [importlib.import_module(f'robopocket_ros.nodes.{info.name}')
            for info in pkgutil.iter_modules(robopocket_ros.nodes.__path__)
            if not info.ispkg]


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
    path = _write_params(tmp_path / 'demo.yaml', 'demo', _nested(config_defaults(DemoConfig)))
    assert yaml_mismatches('demo', DemoConfig, path) == []


def test_yaml_check_reports_missing_unknown_and_changed_values(tmp_path: Path) -> None:
    values = config_defaults(DemoConfig)
    del values['depth']
    values.update({'rate_hz': 31.0, 'enabled': 1, 'colour': 'red', 'limits.speed': 2.5})
    path = _write_params(tmp_path / 'demo.yaml', 'demo', _nested(values))
    assert yaml_mismatches('demo', DemoConfig, path) == [
        'colour: not a field of DemoConfig', 'depth: missing',
        'enabled: yaml 1 != default True', 'limits.speed: yaml 2.5 != default 3.0',
        'rate_hz: yaml 31.0 != default 30.0']
    other = _write_params(tmp_path / 'other.yaml', 'validator', config_defaults(DemoConfig))
    assert yaml_mismatches('demo', DemoConfig, other) == [
        f"{other} must hold only demo: ros__parameters: ..., got ['validator']"]


def test_every_file_in_nodes_is_a_node_program_naming_itself_and_its_config() -> None:
    for module in node_modules():
        short = module.__name__.rsplit('.', 1)[1]
        assert defines_a_node(module) and callable(getattr(module, 'main', None)), (
            f'{module.__name__} is not a node program: helpers belong in nodes/kit/')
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
                                                      _nested(config_defaults(DemoConfig)))))
    for node_name, config_type, path in checked:
        node = _node(ros_context, '--params-file', str(path), name=node_name)
        assert declare_config(node, config_type) == config_type(), node_name
        node.destroy_node()


def test_every_node_parameter_has_a_description_and_every_live_name_exists() -> None:
    for module in node_modules():
        if not hasattr(module, 'NODE_NAME'):
            continue
        config_type = config_type_of(module)
        declared = leaves(config_type)
        missing = [leaf.name for leaf in declared if not leaf.field.metadata.get(DESCRIPTION)]
        assert missing == [], f'{module.NODE_NAME}: no description for {missing}'
        for name in getattr(module, 'LIVE', ()):
            assert any(leaf.name == name or leaf.name.startswith(f'{name}.')
                       for leaf in declared), f'{module.NODE_NAME}: LIVE {name} is no parameter'


# Live parameters change what each node does -------------------------------------------------

def test_validator_thresholds_apply_to_the_next_frames(
        ros_context: Context, executor: SingleThreadedExecutor) -> None:
    from test_validator_node import DT_NS, T0_NS, FakeBridge, circle

    from robopocket_ros.kinematics import RobotModel
    from robopocket_ros.nodes.validator import ValidatorNode
    from robopocket_ros.util.paths import config_file

    model = RobotModel(config_file('rizon4_robotiq.urdf'))
    validator = ValidatorNode(context=ros_context, parameter_overrides=[
        Parameter('devices', value=['pocket_left'])])
    bridge = FakeBridge(ros_context, ['pocket_left'])
    executor.add_node(validator)
    executor.add_node(bridge.node)
    verdicts = bridge.verdicts['pocket_left']
    k = 0

    def send_until(count: int) -> bool:
        nonlocal k
        if bridge.ready('pocket_left'):
            bridge.send('pocket_left', circle(model, k), T0_NS + k * DT_NS)
            k += 1
        return len(verdicts) >= count

    try:
        spin_until(executor, lambda: send_until(5), 20, 'verdicts at the default radius')
        assert all(v.valid for v in verdicts)
        refused = validator.set_parameters([Parameter('queue_size', value=10)])[0]
        assert not refused.successful and 'read-only' in refused.reason
        bad = validator.set_parameters([Parameter('feasibility.singularity_warn', value=90.0)])
        assert not bad[0].successful and 'singularity_warn <= singularity_error' in bad[0].reason
        smaller = validator.set_parameters([Parameter('feasibility.workspace_radius', value=0.1)])
        assert smaller[0].successful
        before = len(verdicts)
        spin_until(executor, lambda: send_until(before + 5), 20, 'verdicts at radius 0.1 m')
        assert all('out_of_workspace' in v.reasons for v in verdicts[before + 2:])
    finally:
        validator.destroy_node()
        bridge.node.destroy_node()


def test_bag_replay_loop_false_ends_a_loop(ros_context: Context, tmp_path: Path) -> None:
    from dataset_helpers import line_episode, make_meta, write_episode

    from robopocket_ros.dataset import DataRoot
    from robopocket_ros.nodes.bag_replay import BagReplayNode

    root = DataRoot(tmp_path / 'data')
    root.acquire()
    bag = write_episode(root, make_meta('ep', start_ns=10**18),
                        line_episode('pocket_left', 10**18, 4, images=False)).path
    root.release()
    node = BagReplayNode(context=ros_context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {'path': str(bag), 'loop': True, 'rate': 20.0,
                                           'delay_s': 0.0, 'exit_when_done': False}.items()])
    try:
        wait_until(lambda: node.published > 30, 20, 'a few passes of the loop')
        assert not node.done.is_set()
        assert node.set_parameters([Parameter('loop', value=False)])[0].successful
        wait_until(node.done.is_set, 20, 'the replay to finish after its pass')
    finally:
        node.destroy_node()


def test_phone_bridge_feedback_rate_applies_to_the_next_verdicts(
        ros_context: Context, executor: SingleThreadedExecutor) -> None:
    from bridge_rig import running_bridge
    from conftest import free_port

    with running_bridge(ros_context, executor, free_port()) as bridge:
        slow = bridge.set_parameters([Parameter('bridge.feedback_rate_hz', value=1)])[0]
        assert slow.successful
        assert bridge.config.bridge.feedback_rate_hz == 1.0
        device = bridge._device('pocket_left')
        now = 10**18
        assert device.throttle.admit(True, now) and not device.throttle.admit(True, now + 10**8)
        fast = bridge.set_parameters([Parameter('bridge.feedback_rate_hz', value=100.0)])[0]
        assert fast.successful and bridge._device('pocket_left').throttle.admit(True, now)
        assert bridge._device('pocket_left').throttle.admit(True, now + 10**8)
        port = bridge.set_parameters([Parameter('bridge.port', value=1)])[0]
        assert not port.successful and 'read-only' in port.reason


def test_an_override_the_node_does_not_declare_is_refused_naming_the_nearest(
    ros_context: Context,
) -> None:
    node = _node(ros_context, '-p', 'rat_hz:=10.0', name='demo')
    with pytest.raises(UnknownParameterError) as err:
        declare_config(node, DemoConfig)
    assert str(err.value) == ("demo: unknown parameter 'rat_hz' (nearest declared: 'rate_hz'): "
                              'not declared by this node')


def test_a_flat_name_that_moved_under_a_prefix_is_named_with_its_new_prefix(
    ros_context: Context,
) -> None:
    from robopocket_ros.nodes.phone_bridge import PhoneBridgeConfig

    node = _node(ros_context, '-p', 'port:=9000', '-p', 'token:=X', name='phone_bridge')
    with pytest.raises(UnknownParameterError) as err:
        declare_config(node, PhoneBridgeConfig)
    assert str(err.value) == (
        "phone_bridge: unknown parameter 'port' (nearest declared: 'bridge.port'), 'token' "
        "(nearest declared: 'bridge.token'): not declared by this node")


def test_phone_bridge_given_an_old_flat_name_exits_at_start_with_one_line(
    ros_env: dict[str, str],
) -> None:
    proc = subprocess.run(
        [sys.executable, '-m', 'robopocket_ros.nodes.phone_bridge', '--ros-args',
         '-p', 'port:=9000', '-p', 'token:=X'],
        env=ros_env, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1] == (
        "error: phone_bridge: unknown parameter 'port' (nearest declared: 'bridge.port'), "
        "'token' (nearest declared: 'bridge.token'): not declared by this node")
