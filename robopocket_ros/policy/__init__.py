"""Diffusion Policy (docs/policy.md): network, schedulers, normaliser, checkpoint, policy."""

from robopocket_ros.policy.checkpoint import Checkpoint, CheckpointError
from robopocket_ros.policy.config import EncoderConfig, PolicyConfig, PolicyConfigError
from robopocket_ros.policy.encoder import EncoderError
from robopocket_ros.policy.model import DiffusionModel
from robopocket_ros.policy.normalizer import Normalizer, NormalizerError
from robopocket_ros.policy.policy import DiffusionPolicy, PolicyError, resolve_device

__all__ = [
    'Checkpoint',
    'CheckpointError',
    'DiffusionModel',
    'DiffusionPolicy',
    'EncoderConfig',
    'EncoderError',
    'Normalizer',
    'NormalizerError',
    'PolicyConfig',
    'PolicyConfigError',
    'PolicyError',
    'resolve_device',
]
