"""What every export reads: the selected episodes, resampled to the export rate.

An exported step is a tick every ``1 / fps`` seconds from the episode's first frame; each
tick holds the latest frame at or before it (the same zero-order hold the training samples
use, docs/dataset.md). The state is the TCP pose in the robot base frame (position in
metres, orientation as an axis-angle vector in radians) and the gripper width in metres;
the action of a step is the next step's state (the last step repeats its own).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np
import numpy.typing as npt

from robopocket_ros.dataset import DataRoot, EpisodeReader, EpisodeRecord
from robopocket_ros.dataset.meta import EpisodeMeta
from robopocket_ros.dataset.reading.reader import HOLD_SLACK_NS, hold_indices, tick_stamps
from robopocket_ros.domain.events import EpisodeKind, Outcome
from robopocket_ros.domain.observation import TimedFrame, decode_jpeg
from robopocket_ros.export.errors import ExportError
from robopocket_ros.geometry import invert, rotation_log
from robopocket_ros.util.atomic import fsync_path
from robopocket_ros.wire.topics import EXTRAS_PREFIX, device_topic

STATE_NAMES: tuple[str, ...] = ('tcp_x', 'tcp_y', 'tcp_z', 'tcp_rx', 'tcp_ry', 'tcp_rz',
                                'gripper_width')
"""The named values of a state and of an action, in order."""
EXTRA = 'robopocket_ros[export]'
"""The optional dependency set the exports need."""


def require(module: str) -> ModuleType:
    """Import one of the export extra's modules, or fail with one line naming the extra."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ExportError(f'exporting needs {module.split(".")[0]}: '
                          f"pip install '{EXTRA}' ({exc})") from exc


@dataclass(frozen=True)
class Selection:
    """Which finished episodes an export takes (every filter given must hold)."""

    kind: EpisodeKind | None = None
    task: str | None = None
    outcome: Outcome | None = None
    tags: tuple[str, ...] = ()
    include_incomplete: bool = False

    def records(self, root: DataRoot) -> list[EpisodeRecord]:
        """The matching episodes of ``root``, oldest first."""
        status = None if self.include_incomplete else 'complete'
        return [r for r in root.episodes(kind=self.kind, task=self.task, status=status)
                if (self.outcome is None or r.meta.outcome == self.outcome)
                and set(self.tags) <= set(r.meta.tags)]


def recorded_extras(record: EpisodeRecord) -> frozenset[str]:
    """The names of the extras streams an episode's bag holds (read from its topic list)."""
    with EpisodeReader(record) as reader:
        root = device_topic(reader.meta.device, EXTRAS_PREFIX)
        return frozenset(t[len(root):] for t in reader.topics() if t.startswith(root))


@dataclass(frozen=True)
class ExportEpisode:
    """One episode at the export rate: ``T`` steps of state, action and what was recorded."""

    meta: EpisodeMeta
    fps: float
    stamps_ns: npt.NDArray[np.int64]                 # (T,) the tick of each step
    state: npt.NDArray[np.float64]                   # (T, 7) see STATE_NAMES
    action: npt.NDArray[np.float64]                  # (T, 7) the next step's state
    valid: npt.NDArray[np.bool_]                     # (T,) the validator's verdict
    extras: dict[str, npt.NDArray[np.float32]] = field(default_factory=dict)   # (T, d)
    jpegs: tuple[bytes, ...] | None = None           # T JPEGs, None without images
    base_in_world: npt.NDArray[np.float64] | None = None  # robot base (4×4), None: world

    @property
    def length(self) -> int:
        """Number of steps."""
        return len(self.stamps_ns)

    @property
    def timestamps(self) -> npt.NDArray[np.float64]:
        """Seconds of each step from the episode's first step (``index / fps``)."""
        return np.arange(self.length, dtype=np.float64) / self.fps

    def image(self, step: int) -> npt.NDArray[np.uint8]:
        """The step's camera image, RGB (H, W, 3) uint8."""
        if self.jpegs is None:
            raise ExportError(f'episode {self.meta.episode_id} was loaded without images')
        return decode_jpeg(self.jpegs[step])


def load_episode(record: EpisodeRecord, fps: float, images: bool = True,
                 extras: Sequence[str] = ()) -> ExportEpisode:
    """Read and resample one episode; ticks before the first frame that has an image (if
    ``images``) and every stream of ``extras`` are left out. May have no step at all."""
    if not fps > 0:
        raise ExportError(f'export rate must be positive, got {fps} fps')
    with EpisodeReader(record) as reader:
        frames = reader.frames(images=images)
        base = reader.robot_base()
    missing = [name for name in extras if not any(name in f.extras for f in frames)]
    if missing:
        raise ExportError(f'episode {record.meta.episode_id} records no extras {missing}')
    period_ns = round(1e9 / fps)
    picks: list[TimedFrame] = []
    ticks: list[int] = []
    if frames:
        stamps = [f.stamp_ns for f in frames]
        all_ticks = tick_stamps(stamps[0], stamps[-1], period_ns)
        held = hold_indices(stamps, all_ticks, HOLD_SLACK_NS)
        for tick, index in zip(all_ticks, held, strict=True):
            frame = frames[index]
            ready = (not images or frame.jpeg is not None) and \
                all(name in frame.extras for name in extras)
            if picks or ready:
                picks.append(frame)
                ticks.append(tick)
    state = _states(picks, base)
    action = np.concatenate([state[1:], state[-1:]]) if len(state) else state
    return ExportEpisode(
        meta=record.meta, fps=fps, stamps_ns=np.array(ticks, dtype=np.int64),
        state=state, action=action, valid=np.array([f.valid for f in picks], dtype=bool),
        extras={name: np.array([f.extras[name] for f in picks], dtype=np.float32)
                .reshape(len(picks), -1 if picks else 0) for name in extras},
        jpegs=tuple(f.jpeg for f in picks if f.jpeg is not None) if images else None,
        base_in_world=base)


def _states(frames: Sequence[TimedFrame],
            base: npt.NDArray[np.float64] | None) -> npt.NDArray[np.float64]:
    """(T, 7) states: TCP in the base frame (position, axis-angle) and gripper width."""
    to_base = np.eye(4) if base is None else invert(base)
    out = np.zeros((len(frames), len(STATE_NAMES)), dtype=np.float64)
    for row, frame in zip(out, frames, strict=True):
        tcp = to_base @ frame.tcp_pose
        row[:3] = tcp[:3, 3]
        row[3:6] = rotation_log(tcp[:3, :3])
        row[6] = frame.gripper_width
    return out


@dataclass
class ExportSummary:
    """What an export wrote."""

    out: Path
    episodes: int = 0
    frames: int = 0
    skipped: list[tuple[str, str]] = field(default_factory=list)   # (episode id, why)
    seconds: float = 0.0

    @property
    def bytes(self) -> int:
        """Size of the output on disk."""
        if self.out.is_file():
            return self.out.stat().st_size
        return sum(p.stat().st_size for p in self.out.rglob('*') if p.is_file())


@contextlib.contextmanager
def staged_output(out: Path, force: bool = False) -> Iterator[Path]:
    """A fresh sibling path to write the export into, moved to ``out`` when the block ends
    without an error (an existing ``out`` is refused, or replaced only then with ``force``);
    a failed or interrupted export leaves ``out`` as it was and no staging behind."""
    out = out.expanduser().absolute()
    if out.exists() and not force:
        raise ExportError(f'{out} exists: choose another output or pass --force to replace it')
    if not out.parent.is_dir():
        raise ExportError(f'the folder of {out} does not exist')
    stage = out.with_name(f'.{out.name}.partial-{os.getpid()}')
    _remove(stage)
    try:
        yield stage
        if out.exists():
            _remove(out)
        os.replace(stage, out)
    finally:
        _remove(stage)
    fsync_path(out.parent)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
