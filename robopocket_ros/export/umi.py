"""``robopocket export umi``: episodes as a UMI replay buffer (docs/export.md, *UMI*).

The output is what UMI's ``ReplayBuffer.copy_from_store(zarr.ZipStore(path))`` loads: a
zarr format 2 store in an uncompressed zip file with the groups ``data`` (one array per key,
time first, each as long as the whole buffer) and ``meta`` (``episode_ends``, the cumulative
end index of each episode). Episodes stream one by one into a zarr directory beside the
output (an entry of a zip file cannot be rewritten, and appending rewrites the last chunk),
which is zipped when every episode is in.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from robopocket_ros.dataset import EpisodeRecord
from robopocket_ros.domain.observation import resize_square
from robopocket_ros.export.errors import ExportError
from robopocket_ros.export.source import (
    ExportEpisode,
    ExportSummary,
    load_episode,
    require,
    staged_output,
)

EEF_POS = 'robot0_eef_pos'
EEF_ROT = 'robot0_eef_rot_axis_angle'
GRIPPER_WIDTH = 'robot0_gripper_width'
DEMO_START_POSE = 'robot0_demo_start_pose'
DEMO_END_POSE = 'robot0_demo_end_pose'
VALID = 'robopocket_valid'
STAMP_NS = 'robopocket_stamp_ns'
CAMERA = 'camera0_rgb'
EPISODE_ENDS = 'episode_ends'
META_ATTR = 'robopocket'
"""The attribute of the ``meta`` group that describes the exported episodes (JSON)."""

LOW_DIM: dict[str, tuple[np.dtype[Any], tuple[int, ...]]] = {
    EEF_POS: (np.dtype(np.float32), (3,)),
    EEF_ROT: (np.dtype(np.float32), (3,)),
    GRIPPER_WIDTH: (np.dtype(np.float32), (1,)),
    DEMO_START_POSE: (np.dtype(np.float64), (6,)),
    DEMO_END_POSE: (np.dtype(np.float64), (6,)),
    VALID: (np.dtype(np.bool_), ()),
    STAMP_NS: (np.dtype(np.int64), ()),
}
"""The per-step arrays besides the camera: dtype and shape of one step."""
CHUNK_STEPS = 4096
"""Steps per chunk of the per-step arrays (a camera chunk is one frame, as in UMI)."""


@dataclass(frozen=True)
class UmiOptions:
    """How to export: the step rate, the side of the square camera frames, whether to read
    the buffer back and compare it with the episodes before it replaces ``out``."""

    fps: float = 10.0
    image_size: int = 224
    force: bool = False
    progress: bool = True
    verify: bool = True


def umi_columns(episode: ExportEpisode) -> dict[str, npt.NDArray[Any]]:
    """The per-step arrays of one episode (see :data:`LOW_DIM`), ready to append."""
    state, steps = episode.state, episode.length
    return {
        EEF_POS: state[:, 0:3].astype(np.float32),
        EEF_ROT: state[:, 3:6].astype(np.float32),
        GRIPPER_WIDTH: state[:, 6:7].astype(np.float32),
        DEMO_START_POSE: np.repeat(state[:1, :6], steps, axis=0),
        DEMO_END_POSE: np.repeat(state[-1:, :6], steps, axis=0),
        VALID: episode.valid.astype(np.bool_),
        STAMP_NS: episode.stamps_ns.astype(np.int64),
    }


def camera_frames(episode: ExportEpisode, size: int) -> Iterator[npt.NDArray[np.uint8]]:
    """The episode's camera images, centre-cropped and resized to ``size``×``size`` RGB."""
    for step in range(episode.length):
        yield resize_square(episode.image(step), size)


def export_umi(records: Sequence[EpisodeRecord], out: Path,
               options: UmiOptions) -> ExportSummary:
    """Write ``records`` as one UMI replay buffer at ``out`` (a zip file); episodes without
    a frame that has an image are skipped, and an export with none at all fails."""
    zarr = require('zarr')
    numcodecs = require('numcodecs')
    if options.image_size < 1:
        raise ExportError(f'image size must be positive, got {options.image_size}')
    began = time.monotonic()
    summary = ExportSummary(out=out.expanduser().absolute())
    with staged_output(out, options.force) as stage, \
            tempfile.TemporaryDirectory(prefix=f'{stage.name}.', dir=stage.parent) as folder:
        store = zarr.DirectoryStore(folder)
        root = zarr.group(store=store)
        data = root.create_group('data')
        compressors = (numcodecs.Blosc(cname='lz4', clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE),
                       numcodecs.Blosc(cname='zstd', clevel=5,
                                       shuffle=numcodecs.Blosc.BITSHUFFLE))
        ends: list[int] = []
        entries: list[dict[str, Any]] = []
        for record in _progress(records, options.progress):
            episode = load_episode(record, options.fps)
            if not episode.length:
                summary.skipped.append((record.meta.episode_id, 'no frame with a camera image'))
                continue
            start = ends[-1] if ends else 0
            _append(data, episode, options.image_size, *compressors)
            ends.append(start + episode.length)
            entries.append(_entry(episode, start))
            summary.episodes += 1
            summary.frames += episode.length
        if not ends:
            raise ExportError(f'none of the {len(records)} selected episodes has a frame '
                              'with a camera image')
        meta = root.create_group('meta')
        meta.array(EPISODE_ENDS, np.array(ends, dtype=np.int64), chunks=(len(ends),),
                   compressor=None)
        meta.attrs[META_ATTR] = {'fps': options.fps, 'image_size': options.image_size,
                                 'episodes': entries}
        with zarr.ZipStore(str(stage), mode='w') as zipped:
            zarr.copy_store(store, zipped)
        problems = verify_umi(stage, records, options) if options.verify else []
        if problems:
            raise ExportError(f'the export does not read back as written: {problems[:3]}')
    summary.seconds = time.monotonic() - began
    return summary


def _progress(records: Sequence[EpisodeRecord], shown: bool) -> Iterator[EpisodeRecord]:
    from tqdm import tqdm

    yield from tqdm(records, disable=not shown, unit='episode', desc='umi',
                    dynamic_ncols=True)


def _append(data: Any, episode: ExportEpisode, size: int, low_dim: Any, images: Any) -> None:
    """Append one episode to every array of the ``data`` group (made on first use) with
    the compressors of the per-step arrays and of the camera frames."""
    for key, column in umi_columns(episode).items():
        if key not in data:
            data.zeros(key, shape=(0, *column.shape[1:]), dtype=column.dtype,
                       chunks=(CHUNK_STEPS, *column.shape[1:]), compressor=low_dim)
        data[key].append(column)
    shape = (size, size, 3)
    if CAMERA not in data:
        data.zeros(CAMERA, shape=(0, *shape), dtype=np.uint8, chunks=(1, *shape),
                   compressor=images)
    camera = data[CAMERA]
    start = camera.shape[0]
    camera.resize((start + episode.length, *shape))
    for step, frame in enumerate(camera_frames(episode, size)):
        camera[start + step] = frame


def _entry(episode: ExportEpisode, start: int) -> dict[str, Any]:
    """What the buffer keeps of an episode besides its arrays (JSON)."""
    base = episode.base_in_world
    return {'episode_id': episode.meta.episode_id, 'start': start,
            'end': start + episode.length,
            'frame': 'world' if base is None else 'robot_base',
            'robot_base_in_world': None if base is None else base.tolist(),
            'meta': episode.meta.to_dict()}


def verify_umi(out: Path, records: Sequence[EpisodeRecord], options: UmiOptions) -> list[str]:
    """Read an export back with plain zarr and compare it with its source episodes (loaded
    again as the export loads them): layout, dtypes, ``episode_ends``, every step's values
    and every camera frame, exactly. Returns what differs (empty when all matches)."""
    zarr = require('zarr')
    problems: list[str] = []
    with zarr.ZipStore(str(out), mode='r') as store:
        root = zarr.open_group(store=store, mode='r')
        data, meta = root['data'], root['meta']
        ends = meta[EPISODE_ENDS][:]
        exported: list[str] = []
        start = 0
        for record in records:
            episode = load_episode(record, options.fps)
            if not episode.length:
                continue
            name, end = episode.meta.episode_id, start + episode.length
            if len(exported) >= len(ends) or ends[len(exported)] != end:
                return [f'episode {name} should end at step {end}']
            exported.append(name)
            for key, column in umi_columns(episode).items():
                if key in data and not np.array_equal(data[key][start:end], column):
                    problems.append(f'{key} of episode {name} differs')
            for step, frame in enumerate(camera_frames(episode, options.image_size)):
                if CAMERA in data and not np.array_equal(data[CAMERA][start + step], frame):
                    problems.append(f'{CAMERA} of episode {name} differs at step {step}')
                    break
            start = end
        problems += _layout_problems(data, ends, start, options.image_size)
        listed = [e.get('episode_id') for e in meta.attrs.get(META_ATTR, {}).get('episodes', [])]
        if listed != exported:
            problems.append(f'meta/.zattrs lists episodes {listed}, expected {exported}')
    return problems


def _layout_problems(data: Any, ends: npt.NDArray[np.int64], steps: int,
                     size: int) -> list[str]:
    problems = []
    if ends.dtype != np.int64 or len(ends) == 0 or ends[-1] != steps:
        problems.append(f'episode_ends {ends.tolist()} ({ends.dtype}) should end at {steps}')
    layout = {**LOW_DIM, CAMERA: (np.dtype(np.uint8), (size, size, 3))}
    for key, (dtype, shape) in layout.items():
        if key not in data:
            problems.append(f'data/{key} is missing')
        elif data[key].dtype != dtype or data[key].shape != (steps, *shape):
            problems.append(f'data/{key} is {data[key].dtype} {data[key].shape}, '
                            f'expected {dtype} {(steps, *shape)}')
    extra = sorted(set(data.array_keys()) - set(layout))
    if extra:
        problems.append(f'unexpected arrays {extra}')
    return problems
