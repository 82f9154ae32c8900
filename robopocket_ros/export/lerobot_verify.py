"""Reading a LeRobot export back and comparing every frame with its recorded source.

:func:`verify_lerobot` reads the data parquet files (pyarrow) and the videos (PyAV) in order,
re-reads each episode's bag at the dataset's rate, and raises an
:class:`~robopocket_ros.export.errors.ExportError` at the first difference: state, action,
extras and validity must equal the source as float32 / bool, the index columns must count
up, each decoded video frame must sit at its timestamp (within LeRobot's 1e-4 s) and match
the source image to within :data:`IMAGE_TOLERANCE`, and no file may hold a row or a frame
more or less than the episodes list.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from robopocket_ros.dataset import EpisodeRecord
from robopocket_ros.domain.observation import decode_jpeg
from robopocket_ros.export import lerobot_format as fmt
from robopocket_ros.export.errors import ExportError
from robopocket_ros.export.source import ExportEpisode, load_episode, require
from robopocket_ros.export.video import decode_frames

IMAGE_TOLERANCE = 8.0
"""Largest mean absolute difference (0..255 levels) of a frame from its source image."""
TIMESTAMP_TOLERANCE_S = 1e-4
"""LeRobot's default ``tolerance_s`` between a queried and a decoded frame's time."""


def verify_lerobot(root: Path, records: Sequence[EpisodeRecord]) -> int:
    """Check the dataset at ``root`` against ``records`` (those it was exported from);
    returns the number of frames checked."""
    pq = require('pyarrow.parquet')
    info = fmt.read_json(root / fmt.INFO)
    fps = int(info['fps'])
    features = info['features']
    extras = [key[len(fmt.EXTRAS):] for key in features if key.startswith(fmt.EXTRAS)]
    sidecar = [json.loads(line) for line in (root / fmt.SIDECAR).read_text().splitlines()]
    episodes = pq.read_table(root / fmt.EPISODES).to_pylist()
    tasks = pq.read_table(root / fmt.TASKS).to_pydict()
    task_index = dict(zip(tasks['__index_level_0__'], tasks['task_index'], strict=True))
    if not len(sidecar) == len(episodes) == info['total_episodes']:
        raise ExportError(f'{root}: {len(episodes)} episodes listed, {len(sidecar)} in the '
                          f'sidecar, {info["total_episodes"]} in info.json')
    by_id = {r.meta.episode_id: r for r in records}
    exported = {entry['episode_id'] for entry in sidecar}
    for candidate in records:
        if candidate.meta.episode_id not in exported and \
                candidate.meta.frames and \
                load_episode(candidate, fps, extras=extras).length:
            raise ExportError(f'{root}: episode {candidate.meta.episode_id} is missing')
    rows = _Rows()
    frames = _Frames(fps) if features[fmt.CAMERA]['dtype'] == 'video' else None
    height, width = features[fmt.CAMERA]['shape'][:2]
    total = 0
    for index, (entry, row) in enumerate(zip(sidecar, episodes, strict=True)):
        record = by_id.get(entry['episode_id'])
        if record is None:
            raise ExportError(f'{root}: episode {entry["episode_id"]} is not among the sources')
        source = load_episode(record, fps, extras=extras)
        where = f'{root}: episode {index} ({record.meta.episode_id})'
        task = record.meta.task or fmt.DEFAULT_TASK
        expected = (index, index, source.length, total, total + source.length, [task])
        got = (row['episode_index'], entry['episode_index'], row['length'],
               row['dataset_from_index'], row['dataset_to_index'], row['tasks'])
        if got != expected:
            raise ExportError(f'{where}: listed as (index, sidecar index, length, from, to, '
                              f'tasks) {got}, expected {expected}')
        data = rows.take(root / fmt.DATA_PATH.format(
            chunk_index=row['data/chunk_index'], file_index=row['data/file_index']),
            source.length, where)
        _compare_columns(data, source, extras, (index, total, task_index[task]), where)
        if frames is None:
            images: Iterator[npt.NDArray[np.uint8]] = (
                decode_jpeg(cell['bytes']) for cell in data.column(fmt.CAMERA).to_pylist())
        else:
            key = f'videos/{fmt.CAMERA}/'
            video = root / fmt.VIDEO_PATH.format(
                video_key=fmt.CAMERA, chunk_index=row[key + 'chunk_index'],
                file_index=row[key + 'file_index'])
            if row[key + 'to_timestamp'] - row[key + 'from_timestamp'] - source.length / fps \
                    > TIMESTAMP_TOLERANCE_S:
                raise ExportError(f'{where}: video span does not hold {source.length} frames')
            images = frames.take(video, row[key + 'from_timestamp'], source.length, where)
        _compare_images(images, source, height, width, where)
        total += source.length
    rows.finish()
    if frames is not None:
        frames.finish()
    if total != info['total_frames']:
        raise ExportError(f'{root}: {total} frames, info.json says {info["total_frames"]}')
    return total


def _compare_columns(data: Any, source: ExportEpisode, extras: Sequence[str],
                     indices: tuple[int, int, int], where: str) -> None:
    """The episode's rows against the source; ``indices``: episode, first row, task."""
    episode, first, task = indices
    n = source.length
    steps = np.arange(n, dtype=np.int64)
    expected: dict[str, npt.NDArray[Any]] = {
        fmt.STATE: source.state.astype(np.float32),
        fmt.ACTION: source.action.astype(np.float32),
        **{fmt.EXTRAS + name: source.extras[name] for name in extras},
        fmt.VALID: source.valid, 'timestamp': source.timestamps.astype(np.float32),
        'frame_index': steps, 'episode_index': np.full(n, episode, dtype=np.int64),
        'index': steps + first, 'task_index': np.full(n, task, dtype=np.int64)}
    for key, want in expected.items():
        column = data.column(key).combine_chunks()
        values = np.asarray(column.flatten() if want.ndim == 2 else column)
        got = values.reshape(want.shape) if values.size == want.size else values
        if got.shape != want.shape or got.dtype != want.dtype or not np.array_equal(got, want):
            bad = _first_difference(got, want)
            raise ExportError(f'{where}: {key} differs from the source at step {bad}')


def _first_difference(got: npt.NDArray[Any], want: npt.NDArray[Any]) -> int:
    if got.shape != want.shape:
        return 0
    rows = np.nonzero((got != want).reshape(len(want), -1).any(axis=1))[0]
    return int(rows[0]) if len(rows) else 0


def _compare_images(images: Iterator[npt.NDArray[np.uint8]], source: ExportEpisode,
                    height: int, width: int, where: str) -> None:
    for step, got in enumerate(images):
        want = source.image(step)
        if want.shape[:2] != (height, width):
            want = fmt.fit(want, height, width)
        diff = float(np.abs(got.astype(np.int16) - want).mean()) \
            if got.shape == want.shape else np.inf
        if not diff <= IMAGE_TOLERANCE:
            raise ExportError(f'{where}: camera frame {step} differs from the source by '
                              f'{diff:.1f} levels on average (tolerance {IMAGE_TOLERANCE})')


class _Rows:
    """Consecutive rows of the data files, one episode at a time."""

    def __init__(self) -> None:
        self.path: Path | None = None
        self._file: Any = None
        self._group = 0
        self._pending: Any = None

    def take(self, path: Path, n: int, where: str) -> Any:
        """The next ``n`` rows, which must be in ``path``."""
        pa, pq = require('pyarrow'), require('pyarrow.parquet')
        if path != self.path:
            self.finish()
            if not path.is_file():
                raise ExportError(f'{where}: data file {path} is missing')
            self.path, self._file, self._group = path, pq.ParquetFile(path), 0
        parts, have = [], 0
        while have < n:
            if self._pending is not None:
                part, self._pending = self._pending, None
            elif self._group < self._file.num_row_groups:
                part = self._file.read_row_group(self._group)
                self._group += 1
            else:
                raise ExportError(f'{where}: {path} ends after {have} of its {n} rows')
            if part.num_rows > n - have:
                part, self._pending = part.slice(0, n - have), part.slice(n - have)
            parts.append(part)
            have += part.num_rows
        return pa.concat_tables(parts)

    def finish(self) -> None:
        """The current file must hold no further row."""
        if self._file is not None and (self._pending is not None
                                       or self._group < self._file.num_row_groups):
            raise ExportError(f'{self.path} holds rows past its last episode')


class _Frames:
    """Consecutive frames of the video files, one episode at a time."""

    def __init__(self, fps: int) -> None:
        self.fps = fps
        self.path: Path | None = None
        self._frames: Iterator[tuple[float, npt.NDArray[np.uint8]]] = iter(())

    def take(self, path: Path, start_s: float, n: int,
             where: str) -> Iterator[npt.NDArray[np.uint8]]:
        """The next ``n`` frames, which must be in ``path`` from ``start_s`` on."""
        if path != self.path:
            self.finish()
            if not path.is_file():
                raise ExportError(f'{where}: video file {path} is missing')
            self.path, self._frames = path, decode_frames(path)
        for step in range(n):
            item = next(self._frames, None)
            if item is None:
                raise ExportError(f'{where}: {path} ends after {step} of its {n} frames')
            stamp, rgb = item
            if abs(stamp - (start_s + step / self.fps)) > TIMESTAMP_TOLERANCE_S:
                raise ExportError(f'{where}: frame {step} is at {stamp:.4f} s in {path}, '
                                  f'expected {start_s + step / self.fps:.4f} s')
            yield rgb

    def finish(self) -> None:
        """The current file must hold no further frame."""
        if next(self._frames, None) is not None:
            raise ExportError(f'{self.path} holds frames past its last episode')
