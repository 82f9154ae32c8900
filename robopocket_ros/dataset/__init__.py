"""Episode bags (rosbag2, MCAP): writing, crash recovery, the index, reading (docs/dataset.md).

Training samples live in :mod:`robopocket_ros.dataset.samples` (it imports torch).
"""

from robopocket_ros.dataset.cdr import RawMessage
from robopocket_ros.dataset.meta import DatasetError, EpisodeMeta, make_episode_id
from robopocket_ros.dataset.reader import EpisodeReader, align_frames, replay_trajectory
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
    'align_frames',
    'make_episode_id',
    'read_bag_meta',
    'replay_trajectory',
]
