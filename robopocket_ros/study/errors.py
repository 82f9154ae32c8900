"""The errors of robopocket_ros.study."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class StudyError(RobopocketError):
    """The study cannot start or go on; the message says what to do."""


class StudyStopped(RobopocketError):  # noqa: N818 (not an error: the caller asked for it)
    """The run stopped after the number of units it was asked to finish (``--stop-after``)."""
