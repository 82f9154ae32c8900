"""The policy package's error (its own module, so every policy module can import it)."""

from __future__ import annotations

from robopocket_ros.errors import RobopocketError


class PolicyError(RobopocketError):
    """The policy package's error: a query the policy cannot answer (wrong observation
    shape, missing image, unknown device); its subclasses name a bad config, normaliser,
    checkpoint or encoder."""
