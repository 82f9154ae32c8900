"""Training samples: episodes resampled to 10 Hz, observations and masked action windows.

A sample is taken at every tick ``t_k = t_0 + k · period`` of an episode (``t_0`` = its first
frame). The frame of a tick is the latest recorded frame at or before it (zero-order hold,
5 ms slack: :data:`~robopocket_ros.dataset.reader.HOLD_SLACK_NS`). Its observation is
:func:`robopocket_ros.observation.build_observation` of that frame, with the episode's robot
base pose as reference (world when none was recorded or ``use_robot_base`` is False). Its
action is the ``pred_horizon`` ticks after it, encoded by
:func:`robopocket_ros.actions.encode_actions` (pose relative to the current one + width).
Steps past the episode's last tick are masked out (``action_mask`` False, values 0), not
padded. A window is dropped when any recorded frame it spans (from its tick to its last
masked-in step) is invalid, when fewer than ``min_valid_steps`` steps are masked in, or
when the spec needs an image and none has been recorded yet at its tick.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import Dataset

from robopocket_ros.actions import ACTION_DIM, encode_actions
from robopocket_ros.dataset.meta import DatasetError
from robopocket_ros.dataset.reader import HOLD_SLACK_NS, EpisodeReader, hold_indices, tick_stamps
from robopocket_ros.dataset.store import EpisodeRecord
from robopocket_ros.observation import (
    ObservationError,
    ObservationSpec,
    TimedFrame,
    build_observation,
)

F32 = npt.NDArray[np.float32]
LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class SampleStats:
    """Per-dimension statistics of a SampleDataset, for the policy's normaliser.

    Low-dim statistics are over all samples; action statistics over masked-in steps only.
    """

    low_dim_mean: F32
    low_dim_std: F32
    low_dim_min: F32
    low_dim_max: F32
    action_mean: F32
    action_std: F32
    action_min: F32
    action_max: F32
    samples: int
    action_steps: int


@dataclass(frozen=True)
class EpisodeSamples:
    """The samples of one episode, before they are stacked into a dataset."""

    low_dim: F32                                  # (N, D)
    image: npt.NDArray[np.uint8] | None           # (N, 3, H, W)
    action: F32                                   # (N, T, 10)
    action_mask: npt.NDArray[np.bool_]            # (N, T)
    stamp_ns: npt.NDArray[np.int64]               # (N,) tick of each sample
    dropped_invalid: int
    dropped_unobservable: int


def _f32(values: npt.ArrayLike) -> F32:
    return np.asarray(values, dtype=np.float32)


def episode_samples(
    frames: Sequence[TimedFrame],
    spec: ObservationSpec,
    reference: npt.NDArray[np.float64] | None = None,
    pred_horizon: int = 16,
    period_ns: int = 100_000_000,
    min_valid_steps: int = 1,
) -> EpisodeSamples:
    """Samples of one device's frames (stamp order), as defined in the module docstring."""
    if pred_horizon < 1:
        raise DatasetError(f'pred_horizon must be at least 1, got {pred_horizon}')
    if not 1 <= min_valid_steps <= pred_horizon:
        raise DatasetError(f'min_valid_steps must be in 1..{pred_horizon}, got {min_valid_steps}')
    size = spec.image_size
    stamps = [f.stamp_ns for f in frames]
    if not frames:
        ticks: list[int] = []
        held: list[int] = []
    else:
        ticks = tick_stamps(stamps[0], stamps[-1], period_ns)
        held = hold_indices(stamps, ticks, HOLD_SLACK_NS)
    invalid_before = np.concatenate([[0], np.cumsum([not f.valid for f in frames])])
    n = len(ticks)
    low, images, actions, masks, out_stamps = [], [], [], [], []
    dropped = unobservable = 0
    for k in range(n):
        steps = min(pred_horizon, n - 1 - k)
        if steps < min_valid_steps:
            continue
        first, last = held[k], held[k + steps]
        if invalid_before[last + 1] - invalid_before[first]:
            dropped += 1
            continue
        current = frames[first]
        if size is not None and current.jpeg is None:
            unobservable += 1  # before the episode's first image
            continue
        try:
            obs = build_observation(spec, current, reference)
        except ObservationError as exc:
            raise DatasetError(f'tick {ticks[k]}: {exc}') from exc
        future = [frames[held[k + 1 + j]] for j in range(steps)]
        action = np.zeros((pred_horizon, ACTION_DIM), dtype=np.float32)
        action[:steps] = encode_actions(current.tcp_pose,
                                        np.stack([f.tcp_pose for f in future]),
                                        np.array([f.gripper_width for f in future]))
        mask = np.zeros(pred_horizon, dtype=bool)
        mask[:steps] = True
        low.append(obs.low_dim)
        if obs.image is not None:
            images.append(np.ascontiguousarray(obs.image.transpose(2, 0, 1)))
        actions.append(action)
        masks.append(mask)
        out_stamps.append(ticks[k])
    dim = len(low[0]) if low else 0
    return EpisodeSamples(
        low_dim=np.array(low, dtype=np.float32).reshape(len(low), dim),
        image=(np.array(images, dtype=np.uint8).reshape(len(images), 3, size, size)
               if size is not None else None),
        action=np.array(actions, dtype=np.float32).reshape(len(actions), pred_horizon,
                                                           ACTION_DIM),
        action_mask=np.array(masks, dtype=bool).reshape(len(masks), pred_horizon),
        stamp_ns=np.array(out_stamps, dtype=np.int64),
        dropped_invalid=dropped,
        dropped_unobservable=unobservable,
    )


class SampleDataset(Dataset[dict[str, torch.Tensor]]):
    """A deterministic, in-memory torch Dataset of training samples from episode bags.

    Items are ``{'low_dim': float32 (D,), 'action': float32 (T, 10), 'action_mask': bool
    (T,)}`` plus ``'image': uint8 (3, H, W)`` when the spec has an image. The stacked
    arrays (``low_dim``, ``image``, ``action``, ``action_mask``, ``episode_index``,
    ``stamp_ns``) are attributes, for trainers that index whole batches at once.

    A bag that records several devices (a two-arm rig) needs ``device``.
    """

    def __init__(
        self,
        episodes: Sequence[EpisodeRecord | Path | str],
        spec: ObservationSpec,
        pred_horizon: int = 16,
        period_s: float = 0.1,
        *,
        use_robot_base: bool = True,
        min_valid_steps: int = 1,
        device: str | None = None,
    ) -> None:
        self.spec = spec
        self.pred_horizon = pred_horizon
        self.episode_ids: list[str] = []
        self.extras_dims: dict[str, int] = {}
        self.dropped_invalid = 0
        self.dropped_unobservable = 0
        parts: list[EpisodeSamples] = []
        for episode in episodes:
            with EpisodeReader(episode) as reader:
                frames = reader.frames(device, images=spec.image_size is not None)
                reference = reader.robot_base(device) if use_robot_base else None
                if use_robot_base and reference is None:
                    LOG.warning('episode %s recorded no robot_base: its TCP poses stay in '
                                'world', reader.meta.episode_id)
                self._note_extras(reader.meta.episode_id, frames)
                try:
                    part = episode_samples(frames, spec, reference, pred_horizon,
                                           round(period_s * 1e9), min_valid_steps)
                except DatasetError as exc:
                    raise DatasetError(f'episode {reader.meta.episode_id}: {exc}') from exc
                self.episode_ids.append(reader.meta.episode_id)
            parts.append(part)
            self.dropped_invalid += part.dropped_invalid
            self.dropped_unobservable += part.dropped_unobservable
        missing = [n for n in spec.extras if n not in self.extras_dims]
        if missing:
            raise DatasetError(f'the policy needs extras {missing} that no episode recorded')
        dim = spec.low_dim_size(self.extras_dims)
        self.low_dim = np.concatenate([p.low_dim for p in parts]) if parts else np.zeros(
            (0, dim), np.float32)
        self.action = np.concatenate([p.action for p in parts]) if parts else np.zeros(
            (0, pred_horizon, ACTION_DIM), np.float32)
        self.action_mask = np.concatenate([p.action_mask for p in parts]) if parts else (
            np.zeros((0, pred_horizon), bool))
        self.stamp_ns = np.concatenate([p.stamp_ns for p in parts]) if parts else np.zeros(
            0, np.int64)
        self.episode_index = np.concatenate(
            [np.full(len(p.stamp_ns), i, np.int32) for i, p in enumerate(parts)]
        ) if parts else np.zeros(0, np.int32)
        self.image: npt.NDArray[np.uint8] | None = None
        if spec.image_size is not None:
            s = spec.image_size
            self.image = np.concatenate([p.image for p in parts if p.image is not None]) \
                if parts else np.zeros((0, 3, s, s), np.uint8)

    def _note_extras(self, episode_id: str, frames: Sequence[TimedFrame]) -> None:
        for frame in frames:
            for name, values in frame.extras.items():
                dim = int(np.asarray(values).size)
                known = self.extras_dims.setdefault(name, dim)
                if known != dim:
                    raise DatasetError(f'extras {name!r} has {dim} values in episode '
                                       f'{episode_id} but {known} elsewhere')

    def __len__(self) -> int:
        return int(self.action.shape[0])

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        item = {
            'low_dim': torch.from_numpy(self.low_dim[index]),
            'action': torch.from_numpy(self.action[index]),
            'action_mask': torch.from_numpy(self.action_mask[index]),
        }
        if self.image is not None:
            item['image'] = torch.from_numpy(self.image[index])
        return item

    def stats(self) -> SampleStats:
        """Normaliser statistics: low-dim over all samples, actions over masked-in steps."""
        if not len(self):
            raise DatasetError('no samples: cannot compute statistics of an empty dataset')
        steps = self.action[self.action_mask].astype(np.float64)
        low = self.low_dim.astype(np.float64)
        return SampleStats(
            low_dim_mean=_f32(low.mean(0)), low_dim_std=_f32(low.std(0)),
            low_dim_min=_f32(low.min(0)), low_dim_max=_f32(low.max(0)),
            action_mean=_f32(steps.mean(0)), action_std=_f32(steps.std(0)),
            action_min=_f32(steps.min(0)), action_max=_f32(steps.max(0)),
            samples=len(self), action_steps=int(steps.shape[0]),
        )
