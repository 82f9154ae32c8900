"""The errors of robopocket_ros.training."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class TrainingError(RobopocketError):
    """Training that cannot start or go on (bad config, empty dataset, bad resume file)."""
