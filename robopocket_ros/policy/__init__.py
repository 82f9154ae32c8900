"""Diffusion Policy (docs/policy.md): network, schedulers, normaliser, checkpoint, policy."""

from robopocket_ros.policy.backends import BACKENDS, Backend, resolve_backend
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.policy.config import EncoderConfig, PolicyConfig
from robopocket_ros.policy.errors import (
    BackendError,
    CheckpointError,
    EncoderError,
    NormalizerError,
    PolicyConfigError,
    PolicyError,
)
from robopocket_ros.policy.model import DiffusionModel
from robopocket_ros.policy.normalizer import Normalizer
from robopocket_ros.policy.policy import DEVICES, Device, DiffusionPolicy, resolve_device

__all__ = [
    'BACKENDS',
    'DEVICES',
    'Backend',
    'BackendError',
    'Checkpoint',
    'CheckpointError',
    'Device',
    'DiffusionModel',
    'DiffusionPolicy',
    'EncoderConfig',
    'EncoderError',
    'Normalizer',
    'NormalizerError',
    'PolicyConfig',
    'PolicyConfigError',
    'PolicyError',
    'resolve_backend',
    'resolve_device',
]
