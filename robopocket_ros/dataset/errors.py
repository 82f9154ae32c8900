"""The errors of robopocket_ros.dataset."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class DatasetError(RobopocketError):
    """A dataset operation failed: a bad episode, a bad data root, a bag that cannot be read."""


class CdrError(DatasetError):
    """Recorded bytes that are not the message they claim to be."""


class MirrorError(DatasetError):
    """The source is unreachable or sent something that does not check out (retry later)."""


class UnknownEpisodeError(DatasetError):
    """No finished (or, to restore, trashed) episode has the id asked for."""
