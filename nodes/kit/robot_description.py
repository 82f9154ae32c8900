"""The robot description the validator uses, read from the validator's parameter file.

``policy_runner`` and ``sim_robot`` take the arm's URDF, base and tip frames, TCP offset,
IK settings and seed joints from the same file the validator is started with
(``robot_params``; default config/validator.yaml), so that one configuration describes the
robot everywhere.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from robopocket_ros.kinematics import RobotModel
from robopocket_ros.nodes.kit.errors import ParameterError
from robopocket_ros.nodes.kit.parameters import build, convert, flatten, leaves
from robopocket_ros.nodes.validator import NODE_NAME as VALIDATOR
from robopocket_ros.nodes.validator import ValidatorConfig, load_model
from robopocket_ros.util.paths import config_file


def validator_config(path: str) -> ValidatorConfig:
    """The validator's parameters in ``path`` (empty: config/validator.yaml) over its
    defaults; a ``/**`` section applies as well, as it does for the validator."""
    file = Path(path).expanduser() if path else config_file(f'{VALIDATOR}.yaml')
    try:
        data = yaml.safe_load(file.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError(f'cannot read the robot description parameters {file}: {exc}'
                             ) from exc
    given: dict[str, Any] = {}
    for section in ('/**', VALIDATOR, f'/{VALIDATOR}'):
        given.update(flatten((data.get(section) or {}).get('ros__parameters') or {}))
    values = {}
    for leaf in leaves(ValidatorConfig):
        raw = given.get(leaf.name)
        values[leaf.name] = leaf.default if raw is None else convert(raw, leaf.annotation,
                                                                     leaf.name)
    return build(ValidatorConfig, values)


def robot_description(path: str) -> tuple[RobotModel, ValidatorConfig]:
    """The robot model and the validator's configuration of the file at ``path``."""
    config = validator_config(path)
    return load_model(config), config
