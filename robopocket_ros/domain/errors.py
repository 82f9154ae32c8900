"""The base of robopocket_ros's errors.

Every error robopocket_ros raises on purpose is a :class:`RobopocketError`; each subpackage
(or top-level module family) has one subclass, and finer errors subclass that one. A lower
error (an OSError, json, torch, rosbags) is re-raised as the package's error ``from`` it.
Catch ``RobopocketError`` or a subpackage's error, not ValueError. Each subpackage's errors
live in its ``errors.py``; docs/packaging.md (*Errors*) draws the whole tree.
"""

from __future__ import annotations

__all__ = ['CameraModelError', 'EventError', 'ImageDecodeError', 'ObservationError',
           'RobopocketError']


class RobopocketError(Exception):
    """The base of every error robopocket_ros raises on purpose; catch it (or a
    subpackage's), not ValueError."""


class CameraModelError(RobopocketError):
    """Camera intrinsics that cannot describe a camera."""


class ObservationError(RobopocketError):
    """The observation contract's error: a frame lacks what the observation spec asks for
    or cannot be decoded, or actions have the wrong shape (robopocket_ros.domain.actions)."""


class ImageDecodeError(ObservationError):
    """A frame's image bytes that do not decode as a JPEG."""


class EventError(RobopocketError):
    """An episode event that cannot be parsed (or a label that is not one)."""
