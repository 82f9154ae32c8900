"""Episode bags (rosbag2, MCAP), in four subpackages (docs/dataset.md):
:mod:`~robopocket_ros.dataset.catalogue` (the data root, its index, labels),
:mod:`~robopocket_ros.dataset.recording` (the recorder, the episode writer, crash recovery),
:mod:`~robopocket_ros.dataset.reading` (frames, replay, rig pairing, training samples) and
:mod:`~robopocket_ros.dataset.remote` (serving episodes to other hosts, mirroring them);
``meta`` and ``cdr`` are the vocabulary all four share.

Training samples live in :mod:`robopocket_ros.dataset.reading.samples` (it imports torch).
"""

from robopocket_ros.dataset.catalogue.root import EpisodeRecord, read_bag_meta
from robopocket_ros.dataset.cdr import RawMessage
from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.dataset.meta import EpisodeMeta, make_episode_id
from robopocket_ros.dataset.reading.reader import EpisodeReader, align_frames, replay_trajectory
from robopocket_ros.dataset.recording.recovery import RecoveryReport
from robopocket_ros.dataset.recording.root import DataRoot
from robopocket_ros.dataset.recording.writer import EpisodeWriter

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
