"""``robopocket export lerobot``: episodes as a LeRobot v3.0 dataset (docs/export.md).

Episodes stream one by one into ``data/chunk-XXX/file-XXX.parquet`` (one row per step) and,
with video, ``videos/observation.images.camera/chunk-XXX/file-XXX.mp4`` (the episodes' frames
back to back), rolling over to the next file at LeRobot's default sizes; the metadata
(``meta/info.json``, ``tasks.parquet``, ``episodes/…``, ``stats.json`` and the sidecar
``robopocket_episodes.jsonl``) is written at the end. Every frame is then read back and
compared with its source (:func:`~robopocket_ros.export.lerobot_verify.verify_lerobot`)
before the folder is moved into place.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from robopocket_ros.dataset import EpisodeRecord
from robopocket_ros.export import lerobot_format as fmt
from robopocket_ros.export.errors import ExportError
from robopocket_ros.export.lerobot_stats import (
    Stats,
    aggregate,
    image_sample,
    image_stats,
    to_json,
    vector_stats,
)
from robopocket_ros.export.lerobot_verify import verify_lerobot
from robopocket_ros.export.source import (
    ExportEpisode,
    ExportSummary,
    load_episode,
    require,
    staged_output,
)
from robopocket_ros.export.video import VideoWriter, video_info


@dataclass(frozen=True)
class LeRobotOptions:
    """How to export: rate (a whole number of steps per second), videos or images, the
    dataset card's repo id, replacing an existing output, a progress bar, the read-back
    check, and the file sizes at which data and video files roll over."""

    fps: float = 10.0
    video: bool = True
    repo_id: str = 'robopocket/dataset'
    force: bool = False
    progress: bool = True
    verify: bool = True
    data_file_mb: float = fmt.DATA_FILE_MB
    video_file_mb: float = fmt.VIDEO_FILE_MB


def export_lerobot(records: Sequence[EpisodeRecord], out: Path,
                   options: LeRobotOptions) -> ExportSummary:
    """Write ``records`` as a LeRobot v3.0 dataset folder at ``out``."""
    began = time.monotonic()
    fps = fmt.whole_fps(options.fps)
    from tqdm import tqdm

    extras = fmt.common_extras(records)
    no_step = 'no step with a camera image' + (f' and extras {extras}' if extras else '')
    summary = ExportSummary(out=out.expanduser().absolute())
    with staged_output(out, options.force) as stage:
        writer = _DatasetWriter(stage, fps, options)
        try:
            for record in tqdm(records, disable=not options.progress, unit='episode',
                               desc='lerobot', dynamic_ncols=True):
                if not record.meta.frames:
                    summary.skipped.append((record.meta.episode_id, 'no frames'))
                    continue
                episode = load_episode(record, fps, extras=extras)
                if episode.length == 0:
                    summary.skipped.append((record.meta.episode_id, no_step))
                    continue
                writer.add(episode)
                summary.episodes += 1
                summary.frames += episode.length
            if not summary.episodes:
                raise ExportError(f'none of the {len(records)} selected episodes has a step '
                                  'to export')
        finally:
            writer.close()
        writer.finish()
        if options.verify:
            verify_lerobot(stage, records)
    summary.seconds = time.monotonic() - began
    return summary


class _DatasetWriter:
    """The dataset folder as episodes arrive; the features are fixed by the first one."""

    def __init__(self, root: Path, fps: int, options: LeRobotOptions) -> None:
        self.root, self.fps, self.options = root, fps, options
        self.features: dict[str, fmt.Feature] = {}
        self.extras: dict[str, int] = {}
        self.size = (0, 0)
        self.tasks: dict[str, int] = {}
        self.rows: list[dict[str, Any]] = []
        self.sidecar: list[str] = []
        self.stats: dict[str, list[Stats]] = {}
        self.frames = 0
        self.data_slot = fmt.FileSlot(options.data_file_mb)
        self.video_slot = fmt.FileSlot(options.video_file_mb)
        self._parquet: Any = None
        self._video: VideoWriter | None = None
        self._schema: Any = None
        self._images: list[dict[str, Any]] = []     # image mode: this episode's frames

    def add(self, episode: ExportEpisode) -> None:
        """Append one episode (at least one step) to the data and video files."""
        if not self.features:
            height, width = episode.image(0).shape[:2]
            self.size = (height, width)
            self.extras = {name: values.shape[1] for name, values in episode.extras.items()}
            self.features = fmt.features(height, width, self.options.video, self.extras)
            self._schema = fmt.data_schema(self.features)
        for name, dim in self.extras.items():
            if episode.extras[name].shape[1] != dim:
                raise ExportError(f'episode {episode.meta.episode_id}: extras {name!r} has '
                                  f'{episode.extras[name].shape[1]} values per step, the '
                                  f'first exported episode {dim}')
        if episode.jpegs is None or len(episode.jpegs) != episode.length:
            raise ExportError(f'episode {episode.meta.episode_id}: a step lacks its image')
        index = len(self.rows)
        task = episode.meta.task or fmt.DEFAULT_TASK
        task_index = self.tasks.setdefault(task, len(self.tasks))
        columns = self._columns(episode, index, task_index)
        row: dict[str, Any] = {'episode_index': index, 'tasks': [task],
                               'length': episode.length}
        camera = self._write_camera(episode)
        row.update(self._write_data(columns, episode.length))
        row.update(camera)
        for key, values in columns.items():
            if key != fmt.CAMERA:
                self._stat(key, vector_stats(values))
        for key in self.features:
            row.update({f'stats/{key}/{name}': value
                        for name, value in to_json(self.stats[key][-1]).items()})
        row.update({'meta/episodes/chunk_index': 0, 'meta/episodes/file_index': 0})
        self.rows.append(row)
        self.sidecar.append(json.dumps({
            'episode_index': index, 'length': episode.length,
            'first_step_ns': int(episode.stamps_ns[0]), **episode.meta.to_dict()}))
        self.frames += episode.length

    def _columns(self, episode: ExportEpisode, index: int,
                 task_index: int) -> dict[str, npt.NDArray[Any]]:
        steps = np.arange(episode.length, dtype=np.int64)
        out: dict[str, npt.NDArray[Any]] = {
            fmt.STATE: episode.state.astype(np.float32),
            fmt.ACTION: episode.action.astype(np.float32)}
        out.update({fmt.EXTRAS + name: episode.extras[name] for name in self.extras})
        out[fmt.VALID] = episode.valid.astype(bool)
        out['timestamp'] = episode.timestamps.astype(np.float32)
        out['frame_index'] = steps
        out['episode_index'] = np.full(episode.length, index, dtype=np.int64)
        out['index'] = steps + self.frames
        out['task_index'] = np.full(episode.length, task_index, dtype=np.int64)
        return out

    def _write_data(self, columns: dict[str, npt.NDArray[Any]], length: int,
                    ) -> dict[str, Any]:
        pa, pq = require('pyarrow'), require('pyarrow.parquet')
        arrays = []
        for field in self._schema:
            if field.name == fmt.CAMERA:
                arrays.append(pa.array(self._images, field.type))
                continue
            values = columns[field.name]
            if values.ndim == 2 and pa.types.is_fixed_size_list(field.type):
                arrays.append(pa.FixedSizeListArray.from_arrays(
                    pa.array(values.reshape(-1)), values.shape[1]))
            else:
                arrays.append(pa.array(values.reshape(length), field.type))
        table = pa.Table.from_arrays(arrays, schema=self._schema)
        if self.data_slot.place(length) or self._parquet is None:
            if self._parquet is not None:
                self._parquet.close()
            path = self.root / self.data_slot.path(fmt.DATA_PATH)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._parquet = pq.ParquetWriter(path, self._schema, compression='snappy')
        self._parquet.write_table(table)
        self.data_slot.add(length, self.data_slot.bytes + table.nbytes)
        return {'data/chunk_index': self.data_slot.chunk,
                'data/file_index': self.data_slot.file,
                'dataset_from_index': self.frames, 'dataset_to_index': self.frames + length}

    def _write_camera(self, episode: ExportEpisode) -> dict[str, Any]:
        """Encode (video) or keep (images) the episode's frames; note their statistics."""
        sample = image_sample(episode.length)
        sampled: list[npt.NDArray[np.uint8]] = []
        video = self.options.video
        if video:
            self._video_file(episode.length)
            start = self.video_slot.frames
        self._images = []
        assert episode.jpegs is not None
        for step, jpeg in enumerate(episode.jpegs):
            rgb = episode.image(step)
            resized = rgb.shape[:2] != self.size
            if resized:
                rgb = fmt.fit(rgb, *self.size)
            if video:
                assert self._video is not None
                self._video.write(rgb)
            else:
                self._images.append({'bytes': fmt.png(rgb) if resized else jpeg, 'path': None})
            if step in sample:
                sampled.append(rgb)
        self._stat(fmt.CAMERA, image_stats(sampled))
        if not video:
            return {}
        assert self._video is not None
        self.video_slot.add(episode.length, self._video.size_estimate)
        key = f'videos/{fmt.CAMERA}/'
        return {key + 'chunk_index': self.video_slot.chunk,
                key + 'file_index': self.video_slot.file,
                key + 'from_timestamp': start / self.fps,
                key + 'to_timestamp': (start + episode.length) / self.fps}

    def _video_file(self, length: int) -> None:
        if self.video_slot.place(length) or self._video is None:
            if self._video is not None:
                self._video.close()
            path = self.root / self.video_slot.path(fmt.VIDEO_PATH, video_key=fmt.CAMERA)
            self._video = VideoWriter(path, self.fps, *self.size)

    def _stat(self, key: str, stats: Stats) -> None:
        self.stats.setdefault(key, []).append(stats)

    def close(self) -> None:
        """Finish the open data and video files."""
        if self._parquet is not None:
            self._parquet.close()
        if self._video is not None:
            self._video.close()

    def finish(self) -> None:
        """Write the metadata files (after :meth:`close`)."""
        pa, pq = require('pyarrow'), require('pyarrow.parquet')
        if self.options.video:
            self.features[fmt.CAMERA]['info'] = video_info(
                self.root / fmt.VIDEO_PATH.format(video_key=fmt.CAMERA, chunk_index=0,
                                                  file_index=0))
        (self.root / fmt.EPISODES).parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(self.rows), self.root / fmt.EPISODES,
                       compression='snappy')
        fmt.write_tasks(self.root / fmt.TASKS, self.tasks)
        (self.root / fmt.SIDECAR).write_text(''.join(line + '\n' for line in self.sidecar))
        fmt.write_json(self.root / fmt.STATS, {key: to_json(aggregate(stats))
                                                for key, stats in self.stats.items()})
        info = {
            'codebase_version': fmt.CODEBASE_VERSION, 'robot_type': 'robopocket',
            'total_episodes': len(self.rows), 'total_frames': self.frames,
            'total_tasks': len(self.tasks), 'chunks_size': fmt.CHUNKS_SIZE,
            'data_files_size_in_mb': self.options.data_file_mb,
            'video_files_size_in_mb': self.options.video_file_mb,
            'fps': self.fps, 'splits': {'train': f'0:{len(self.rows)}'},
            'data_path': fmt.DATA_PATH,
            'video_path': fmt.VIDEO_PATH if self.options.video else None,
            'features': self.features}
        fmt.write_json(self.root / fmt.INFO, info)
        (self.root / 'README.md').write_text(fmt.card(self.options.repo_id, info))
