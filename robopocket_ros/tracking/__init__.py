"""Tracking-quality checks of a device's pose stream (SLAM state, features, jumps, gaps)."""

from robopocket_ros.tracking.checks import (
    ACCELERATION_SPIKE,
    ANGULAR_JUMP,
    ANGULAR_SPEED,
    LOW_FEATURES,
    POSITION_JUMP,
    SPEED,
    STAMP_GAP,
    STAMP_ORDER,
    WARN_REASONS,
    Latch,
    TrackingChecker,
    TrackingConfig,
    rotation_vector,
)
from robopocket_ros.tracking.errors import TrackingConfigError, TrackingError

__all__ = [
    'ACCELERATION_SPIKE',
    'ANGULAR_JUMP',
    'ANGULAR_SPEED',
    'LOW_FEATURES',
    'POSITION_JUMP',
    'SPEED',
    'STAMP_GAP',
    'STAMP_ORDER',
    'WARN_REASONS',
    'Latch',
    'TrackingChecker',
    'TrackingConfig',
    'TrackingConfigError',
    'TrackingError',
    'rotation_vector',
]
