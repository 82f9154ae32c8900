"""Episode bags (rosbag2, MCAP): writing, crash recovery, the index, reading (docs/dataset.md).

Training samples live in :mod:`robopocket_ros.dataset.samples` (it imports torch).
"""

from robopocket_ros.dataset.meta import DatasetError, EpisodeMeta
from robopocket_ros.dataset.reader import EpisodeReader, RawMessage, replay_trajectory
from robopocket_ros.dataset.store import (
    DataRoot,
    EpisodeRecord,
    EpisodeWriter,
    RecoveryReport,
    read_bag_meta,
)

__all__ = [
    'DataRoot',
    'DatasetError',
    'EpisodeMeta',
    'EpisodeReader',
    'EpisodeRecord',
    'EpisodeWriter',
    'RawMessage',
    'RecoveryReport',
    'read_bag_meta',
    'replay_trajectory',
]
