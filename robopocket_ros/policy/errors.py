"""The policy package's error (its own module, so every policy module can import it)."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class PolicyError(RobopocketError):
    """The policy package's error: a query the policy cannot answer (wrong observation
    shape, missing image, unknown device); its subclasses name a bad config, normaliser,
    checkpoint or encoder."""


class PolicyConfigError(PolicyError):
    """A policy configuration that cannot build a model."""


class NormalizerError(PolicyError):
    """Statistics that cannot normalise (wrong shapes, non-finite values)."""


class ModelHostError(PolicyError):
    """The model process failed: it could not start, or it died during a call."""


class CheckpointError(PolicyError):
    """A checkpoint that cannot be used; the message says what is wrong and what to do."""


class EncoderError(PolicyError):
    """An encoder that cannot be built or whose pretrained weights cannot be loaded."""


class BackendError(PolicyError):
    """A backend that cannot run on the device, or cannot be built for a model."""
