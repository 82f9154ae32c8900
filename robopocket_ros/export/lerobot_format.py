"""The files of a LeRobot v3.0 dataset: paths, features, parquet schemas (docs/export.md).

Checked against LeRobot 0.4.4 (``codebase_version`` v3.0).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from robopocket_ros.dataset import EpisodeRecord
from robopocket_ros.export.errors import ExportError
from robopocket_ros.export.source import STATE_NAMES, recorded_extras, require

CODEBASE_VERSION = 'v3.0'
CHUNKS_SIZE = 1000                 # files per chunk folder
DATA_FILE_MB = 100                 # a data parquet file grows up to about this
VIDEO_FILE_MB = 200                # a video file grows up to about this
INFO = 'meta/info.json'
STATS = 'meta/stats.json'
TASKS = 'meta/tasks.parquet'
EPISODES = 'meta/episodes/chunk-000/file-000.parquet'
SIDECAR = 'meta/robopocket_episodes.jsonl'
CHUNK_FILE = 'chunk-{chunk_index:03d}/file-{file_index:03d}'
DATA_PATH = 'data/' + CHUNK_FILE + '.parquet'
VIDEO_PATH = 'videos/{video_key}/' + CHUNK_FILE + '.mp4'
CAMERA = 'observation.images.camera'
STATE = 'observation.state'
ACTION = 'action'
VALID = 'valid'
EXTRAS = 'observation.extras.'
DEFAULT_TASK = 'robopocket'
"""The task string of episodes recorded without a task."""

Feature = dict[str, Any]


def features(height: int, width: int, video: bool,
             extras: Mapping[str, int]) -> dict[str, Feature]:
    """The dataset's features, in LeRobot's order (the standard index columns last)."""
    vector = {'dtype': 'float32', 'shape': [len(STATE_NAMES)], 'names': list(STATE_NAMES)}
    out: dict[str, Feature] = {
        CAMERA: {'dtype': 'video' if video else 'image', 'shape': [height, width, 3],
                 'names': ['height', 'width', 'channels']},
        STATE: vector, ACTION: dict(vector)}
    for name, dim in extras.items():
        out[EXTRAS + name] = {'dtype': 'float32', 'shape': [dim],
                              'names': [f'{name}.{i}' for i in range(dim)]}
    out[VALID] = {'dtype': 'bool', 'shape': [1], 'names': None}
    out['timestamp'] = {'dtype': 'float32', 'shape': [1], 'names': None}
    for name in ('frame_index', 'episode_index', 'index', 'task_index'):
        out[name] = {'dtype': 'int64', 'shape': [1], 'names': None}
    return out


def common_extras(records: Sequence[EpisodeRecord]) -> list[str]:
    """The extras streams recorded in every episode that has frames."""
    sets = [recorded_extras(r) for r in records if r.meta.frames]
    return sorted(frozenset.intersection(*sets)) if sets else []


def data_schema(feats: Mapping[str, Feature]) -> Any:
    """The arrow schema of the data parquet files (every feature but videos), as the
    ``datasets`` types LeRobot reads them as: a (1,) feature is a plain value, a (d,) one a
    fixed-size list, an image a struct of its encoded bytes and a path."""
    pa = require('pyarrow')
    fields = []
    for key, ft in feats.items():
        if ft['dtype'] == 'video':
            continue
        if ft['dtype'] == 'image':
            kind = pa.struct([('bytes', pa.binary()), ('path', pa.string())])
        else:
            value = pa.from_numpy_dtype(ft['dtype'])
            kind = value if ft['shape'] == [1] else pa.list_(value, ft['shape'][0])
        fields.append(pa.field(key, kind))
    return pa.schema(fields)


def write_tasks(path: Path, tasks: Mapping[str, int]) -> None:
    """``meta/tasks.parquet``: a ``task_index`` column indexed by the task strings, with the
    pandas metadata that makes ``pandas.read_parquet`` give that index back."""
    pa, pq = require('pyarrow'), require('pyarrow.parquet')
    pandas_meta = {
        'index_columns': ['__index_level_0__'], 'column_indexes': [],
        'columns': [
            {'name': 'task_index', 'field_name': 'task_index', 'pandas_type': 'int64',
             'numpy_type': 'int64', 'metadata': None},
            {'name': None, 'field_name': '__index_level_0__', 'pandas_type': 'unicode',
             'numpy_type': 'object', 'metadata': None}],
        'creator': {'library': 'pyarrow', 'version': pa.__version__},
        'pandas_version': '2.2.3'}
    ordered = sorted(tasks, key=tasks.__getitem__)
    table = pa.table({'task_index': pa.array([tasks[t] for t in ordered], pa.int64()),
                      '__index_level_0__': pa.array(ordered, pa.string())})
    pq.write_table(table.replace_schema_metadata({'pandas': json.dumps(pandas_meta)}), path)


@dataclass
class FileSlot:
    """Which chunk and file of a kind the next episode goes to, rolling over to the next
    file (LeRobot's rule) once the current one would grow past ``limit_mb``."""

    limit_mb: float
    chunk: int = 0
    file: int = 0
    frames: int = 0        # in the current file
    bytes: int = 0         # in the current file

    def place(self, frames: int) -> bool:
        """Make room for an episode of ``frames`` frames; True if it starts a new file."""
        if self.frames and (self.bytes + self.bytes / self.frames * frames
                            >= self.limit_mb * 1024 ** 2):
            self.file += 1
            if self.file == CHUNKS_SIZE:
                self.chunk, self.file = self.chunk + 1, 0
            self.frames = self.bytes = 0
            return True
        return False

    def add(self, frames: int, file_bytes: int) -> None:
        """Count an episode of ``frames`` written to the current file, which now holds
        ``file_bytes``."""
        self.frames += frames
        self.bytes = file_bytes

    def path(self, template: str, **keys: str) -> str:
        """The current file's path in the dataset."""
        return template.format(chunk_index=self.chunk, file_index=self.file, **keys)


def whole_fps(fps: float) -> int:
    """The export rate as LeRobot keeps it, a whole number of frames per second."""
    if not fps > 0 or fps != round(fps):
        raise ExportError(f'a LeRobot dataset needs a whole, positive number of frames per '
                          f'second, got {fps}')
    return round(fps)


def fit(rgb: npt.NDArray[np.uint8], height: int, width: int) -> npt.NDArray[np.uint8]:
    """A camera frame resized (area interpolation) to the dataset's ``height`` × ``width``."""
    return np.ascontiguousarray(cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA))


def read_json(path: Path) -> Any:
    """A JSON file's content."""
    return json.loads(path.read_text())


def png(rgb: npt.NDArray[np.uint8]) -> bytes:
    """PNG bytes of an RGB image (lossless: the resized frames of image datasets)."""
    ok, buf = cv2.imencode('.png', np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise ExportError('PNG encoding failed')
    return bytes(buf.tobytes())


def write_json(path: Path, data: Any) -> None:
    """An indented JSON file."""
    path.write_text(json.dumps(data, indent=4) + '\n')


def card(repo_id: str, info: dict[str, Any]) -> str:
    """The dataset card (README.md) with the Hub's front matter."""
    return ('---\ntask_categories:\n- robotics\ntags:\n- LeRobot\n'
            '- robopocket\nconfigs:\n- config_name: default\n  data_files: data/*/*.parquet\n'
            f'---\n\n# {repo_id}\n\nRecorded with robopocket_ros and exported by '
            '`robopocket export lerobot` (LeRobot dataset format v3.0).\n\n'
            f'[meta/info.json](meta/info.json):\n\n```json\n{json.dumps(info, indent=4)}\n'
            '```\n')
