"""The errors of robopocket_ros.dataset."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError


class DatasetError(RobopocketError):
    """A dataset operation failed: a bad episode, a bad data root, a bag that cannot be read."""


class CdrError(DatasetError):
    """Recorded bytes that are not the message they claim to be."""


class DamagedFileError(DatasetError):
    """A data root's file (the index, a bag's metadata) that cannot be read as what it must
    be; the command line treats it as bad input (exit 2)."""


class MirrorError(DatasetError):
    """The source is unreachable or sent something that does not check out (retry later)."""


class UnknownEpisodeError(DatasetError):
    """No finished (or, to restore, trashed) episode has the id asked for."""
