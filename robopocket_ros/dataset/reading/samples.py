"""Training samples: episodes resampled to 10 Hz, observations and masked action windows.

A sample is taken at every tick ``t_k = t_0 + k · period`` of an episode (``t_0`` = its first
frame). The frame of a tick is the latest recorded frame at or before it (zero-order hold,
5 ms slack: :data:`~robopocket_ros.dataset.reading.reader.HOLD_SLACK_NS`). Its observation is
:func:`robopocket_ros.domain.observation.build_observation` of that frame, with the episode's robot
base pose as reference (world when none was recorded or ``use_robot_base`` is False). Its
action is the ``pred_horizon`` ticks after it, encoded by
:func:`robopocket_ros.domain.actions.encode_actions` (pose relative to the current one + width).
Steps past the episode's last tick are masked out (``action_mask`` False, values 0), not
padded. A window is dropped when any recorded frame it spans (from its tick to its last
masked-in step) is invalid, when fewer than ``min_valid_steps`` steps are masked in, or
when the spec needs an image and none has been recorded yet at its tick.

A bimanual spec (``arms``) samples rig episodes only: each left frame is paired with the
right frame nearest in stamp (:func:`~robopocket_ros.dataset.reading.pairing.paired_rig_frames`),
the ticks run on the left arm's stamps, a pair counts as invalid when either frame is, and
the action is both arms' (:func:`robopocket_ros.domain.actions.encode_arm_actions`, 20 values).
When the take recorded the rig's world alignment
(:func:`~robopocket_ros.dataset.reading.pairing.rig_alignments`), each observation has the right
arm's TCP pose and robot base in the left phone's world, mapped by the alignment in force
at the tick's right frame (:func:`robopocket_ros.rig.world.rig_in_left_world`, what the
inference node does live); each arm's actions are relative to its own TCP, in its own
world, so a new alignment mid-take is no motion. Without one the arms share one world.
Episodes of one device are skipped by a bimanual spec, rig episodes by a single-arm spec
unless ``device`` names the arm to take.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import Dataset

from robopocket_ros.dataset.catalogue.root import EpisodeRecord
from robopocket_ros.dataset.errors import DatasetError
from robopocket_ros.dataset.reading.pairing import paired_rig_frames, rig_alignments
from robopocket_ros.dataset.reading.reader import (
    HOLD_SLACK_NS,
    EpisodeReader,
    hold_indices,
    tick_stamps,
)
from robopocket_ros.domain.actions import ACTION_DIM, encode_arm_actions
from robopocket_ros.domain.errors import ImageDecodeError, ObservationError
from robopocket_ros.domain.observation import (
    ObservationSpec,
    RigFrames,
    RigReferences,
    TimedFrame,
    build_observation,
)
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.rig.world import rig_in_left_world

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
    action: F32                                   # (N, T, 10 · arms)
    action_mask: npt.NDArray[np.bool_]            # (N, T)
    stamp_ns: npt.NDArray[np.int64]               # (N,) tick of each sample
    dropped_invalid: int
    dropped_unobservable: int
    undecodable: int = 0
    """Of the unobservable windows, those whose image did not decode (bytes that start
    like a JPEG and are not one)."""


def _f32(values: npt.ArrayLike) -> F32:
    return np.asarray(values, dtype=np.float32)


def episode_samples(
    frames: Sequence[TimedFrame] | Mapping[str, Sequence[TimedFrame]],
    spec: ObservationSpec,
    reference: npt.NDArray[np.float64] | RigReferences | None = None,
    pred_horizon: int = 16,
    period_ns: int = 100_000_000,
    min_valid_steps: int = 1,
    right_world: FloatArray | None = None,
) -> EpisodeSamples:
    """Samples of one device's frames (stamp order), as defined in the module docstring;
    for a bimanual spec, the rig's paired frames by arm (index for index), each in its
    phone's world, and references, with ``right_world`` the rig's alignment in force at
    each right frame (N, 4, 4; None: one shared world)."""
    if pred_horizon < 1:
        raise DatasetError(f'pred_horizon must be at least 1, got {pred_horizon}')
    if not 1 <= min_valid_steps <= pred_horizon:
        raise DatasetError(f'min_valid_steps must be in 1..{pred_horizon}, got {min_valid_steps}')
    rig = isinstance(frames, Mapping)
    arms = _arm_frames(frames, spec)
    timeline = arms[0]
    if right_world is not None and (not rig or len(right_world) != len(timeline)):
        raise DatasetError(f'right_world needs one alignment per paired frame of a rig '
                           f'({len(timeline)}), got {len(right_world)}')
    size = spec.image_size
    stamps = [f.stamp_ns for f in timeline]
    if not timeline:
        ticks: list[int] = []
        held: list[int] = []
    else:
        ticks = tick_stamps(stamps[0], stamps[-1], period_ns)
        held = hold_indices(stamps, ticks, HOLD_SLACK_NS)
    invalid = [not all(arm[i].valid for arm in arms) for i in range(len(timeline))]
    invalid_before = np.concatenate([[0], np.cumsum(invalid)])
    action_dim = ACTION_DIM * len(arms)
    n = len(ticks)
    low, images, actions, masks, out_stamps = [], [], [], [], []
    dropped = unobservable = undecodable = 0
    for k in range(n):
        steps = min(pred_horizon, n - 1 - k)
        if steps < min_valid_steps:
            continue
        first, last = held[k], held[k + steps]
        if invalid_before[last + 1] - invalid_before[first]:
            dropped += 1
            continue
        current = [arm[first] for arm in arms]
        if size is not None and any(f.jpeg is None for f in current):
            unobservable += 1  # before the episode's first image
            continue
        observed: TimedFrame | RigFrames = current[0]
        references = reference
        if rig:
            observed = dict(zip(spec.arms, current, strict=True))
            if right_world is not None and not isinstance(reference, np.ndarray):
                observed, references = rig_in_left_world(observed, reference,
                                                         right_world[first], spec.arms[1])
        try:
            obs = build_observation(spec, observed, references)
        except ImageDecodeError:
            unobservable += 1
            undecodable += 1
            continue
        except ObservationError as exc:
            raise DatasetError(f'tick {ticks[k]}: {exc}') from exc
        future = [[arm[held[k + 1 + j]] for j in range(steps)] for arm in arms]
        action = np.zeros((pred_horizon, action_dim), dtype=np.float32)
        action[:steps] = encode_arm_actions(
            [f.tcp_pose for f in current],
            [np.stack([f.tcp_pose for f in fs]) for fs in future],
            [np.array([f.gripper_width for f in fs]) for fs in future])
        mask = np.zeros(pred_horizon, dtype=bool)
        mask[:steps] = True
        low.append(obs.low_dim)
        if obs.image is not None:
            images.append(np.ascontiguousarray(obs.image.transpose(2, 0, 1)))
        actions.append(action)
        masks.append(mask)
        out_stamps.append(ticks[k])
    dim = len(low[0]) if low else 0
    shape = spec.image_shape
    return EpisodeSamples(
        low_dim=np.array(low, dtype=np.float32).reshape(len(low), dim),
        image=(np.array(images, dtype=np.uint8).reshape(len(images), 3, shape[0], shape[1])
               if shape is not None else None),
        action=np.array(actions, dtype=np.float32).reshape(len(actions), pred_horizon,
                                                           action_dim),
        action_mask=np.array(masks, dtype=bool).reshape(len(masks), pred_horizon),
        stamp_ns=np.array(out_stamps, dtype=np.int64),
        dropped_invalid=dropped,
        dropped_unobservable=unobservable,
        undecodable=undecodable,
    )


def _arm_frames(frames: Sequence[TimedFrame] | Mapping[str, Sequence[TimedFrame]],
                spec: ObservationSpec) -> list[Sequence[TimedFrame]]:
    """The frames of each arm the spec observes, in its order (one list: a single arm)."""
    if not isinstance(frames, Mapping):
        if spec.arms:
            raise DatasetError(f'a policy of arms {list(spec.arms)} needs frames by arm')
        return [frames]
    missing = [arm for arm in spec.arms if arm not in frames]
    if not spec.arms or missing:
        raise DatasetError(f'frames of arms {sorted(frames)} do not fit a policy of arms '
                           f'{list(spec.arms)}')
    arms = [frames[arm] for arm in spec.arms]
    if len({len(arm) for arm in arms}) != 1:
        raise DatasetError(f'the arms have {[len(a) for a in arms]} frames: pair them first')
    return arms


class SampleDataset(Dataset[dict[str, torch.Tensor]]):
    """A deterministic, in-memory torch Dataset of training samples from episode bags.

    Items are ``{'low_dim': float32 (D,), 'action': float32 (T, A), 'action_mask': bool
    (T,)}`` plus ``'image': uint8 (3, H, W)`` when the spec has an image (A = 10 per arm;
    a bimanual image is both arms' side by side, W = 2 H). The stacked arrays
    (``low_dim``, ``image``, ``action``, ``action_mask``, ``episode_index``, ``stamp_ns``)
    are attributes, for trainers that index whole batches at once.

    A bag that records several devices (a two-arm rig) needs ``device`` or a bimanual spec;
    ``skipped`` lists the episodes whose devices do not fit the spec (module docstring).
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
        if spec.arms and device is not None:
            raise DatasetError(f'a policy of arms {list(spec.arms)} takes both arms of a rig: '
                               f'device {device!r} cannot be chosen')
        self.spec = spec
        self.pred_horizon = pred_horizon
        self.episode_ids: list[str] = []
        self.skipped: list[str] = []
        self.extras_dims: dict[str, int] = {}
        self.dropped_invalid = 0
        self.dropped_unobservable = 0
        action_dim = ACTION_DIM * spec.arm_count
        parts: list[EpisodeSamples] = []
        for episode in episodes:
            with EpisodeReader(episode) as reader:
                meta = reader.meta
                rig = len(meta.devices) == 2
                if (spec.arms and not rig) or (
                        not spec.arms and device is None and len(meta.devices) > 1):
                    LOG.info('episode %s of devices %s skipped: the policy observes %s',
                             meta.episode_id, list(meta.devices),
                             f'arms {list(spec.arms)}' if spec.arms else 'one device')
                    self.skipped.append(meta.episode_id)
                    continue
                devices = meta.devices if spec.arms else (device,)
                frames, reference, right_world = self._read(reader, devices, use_robot_base)
                try:
                    part = episode_samples(frames, spec, reference, pred_horizon,
                                           round(period_s * 1e9), min_valid_steps, right_world)
                except DatasetError as exc:
                    raise DatasetError(f'episode {meta.episode_id}: {exc}') from exc
                if part.undecodable:
                    LOG.warning('episode %s: %d windows left out, their camera image does '
                                'not decode as a JPEG', meta.episode_id, part.undecodable)
                self.episode_ids.append(meta.episode_id)
            parts.append(part)
            self.dropped_invalid += part.dropped_invalid
            self.dropped_unobservable += part.dropped_unobservable
        missing = [n for n in spec.extras if n not in self.extras_dims]
        if missing:
            raise DatasetError(f'the policy needs extras {missing} that no episode recorded')
        dim = spec.low_dim_size(self.extras_dims)
        numbered = [(i, p) for i, p in enumerate(parts) if len(p.stamp_ns)]
        parts = [p for _, p in numbered]     # an empty part's arrays have no columns
        self.low_dim = np.concatenate([p.low_dim for p in parts]) if parts else np.zeros(
            (0, dim), np.float32)
        self.action = np.concatenate([p.action for p in parts]) if parts else np.zeros(
            (0, pred_horizon, action_dim), np.float32)
        self.action_mask = np.concatenate([p.action_mask for p in parts]) if parts else (
            np.zeros((0, pred_horizon), bool))
        self.stamp_ns = np.concatenate([p.stamp_ns for p in parts]) if parts else np.zeros(
            0, np.int64)
        self.episode_index = np.concatenate(
            [np.full(len(p.stamp_ns), i, np.int32) for i, p in numbered]
        ) if parts else np.zeros(0, np.int32)
        self.image: npt.NDArray[np.uint8] | None = None
        shape = spec.image_shape
        if shape is not None:
            self.image = np.concatenate([p.image for p in parts if p.image is not None]) \
                if parts else np.zeros((0, 3, shape[0], shape[1]), np.uint8)

    def _read(self, reader: EpisodeReader, devices: Sequence[str | None], use_robot_base: bool
              ) -> tuple[Sequence[TimedFrame] | dict[str, Sequence[TimedFrame]],
                         npt.NDArray[np.float64] | dict[str, npt.NDArray[np.float64] | None]
                         | None, FloatArray | None]:
        """The frames and robot bases of one device, or of a rig's arms paired by stamp
        with the alignment in force at each right frame (None: none recorded)."""
        spec = self.spec
        arm_frames = [reader.frames(d, images=spec.image_size is not None) for d in devices]
        for frames in arm_frames:
            self._note_extras(reader.meta.episode_id, frames)
        bases = [reader.robot_base(d) if use_robot_base else None for d in devices]
        if use_robot_base and any(b is None for b in bases):
            LOG.warning('episode %s recorded no robot_base: its TCP poses stay in world',
                        reader.meta.episode_id)
        if not spec.arms:
            return arm_frames[0], bases[0], None
        left, right = paired_rig_frames(arm_frames[0], arm_frames[1])
        alignments = rig_alignments(reader)
        return dict(zip(spec.arms, (left, right), strict=True)), dict(
            zip(spec.arms, bases, strict=True)), (
            None if alignments is None else alignments.at([f.stamp_ns for f in right]))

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

    def empty_reason(self) -> str:
        """Why the episodes gave no sample, in one line."""
        read = len(self.episode_ids)
        if not read:
            return (f'none of the {len(self.skipped)} episodes fits the policy\'s arms'
                    if self.skipped else 'no episodes')
        why = []
        if self.dropped_unobservable:
            why.append(f'{self.dropped_unobservable} windows had no camera image (the policy '
                       'observes images: do these episodes carry any?)')
        if self.dropped_invalid:
            why.append(f'{self.dropped_invalid} windows held frames the validator marked '
                       'invalid')
        return (f'{read} episode(s) read, ' + ('; '.join(why) if why else
                                              'each too short for one action step'))

    def stats(self) -> SampleStats:
        """Normaliser statistics: low-dim over all samples, actions over masked-in steps."""
        if not len(self):
            raise DatasetError(f'no samples: {self.empty_reason()}')
        steps = self.action[self.action_mask].astype(np.float64)
        low = self.low_dim.astype(np.float64)
        return SampleStats(
            low_dim_mean=_f32(low.mean(0)), low_dim_std=_f32(low.std(0)),
            low_dim_min=_f32(low.min(0)), low_dim_max=_f32(low.max(0)),
            action_mean=_f32(steps.mean(0)), action_std=_f32(steps.std(0)),
            action_min=_f32(steps.min(0)), action_max=_f32(steps.max(0)),
            samples=len(self), action_steps=int(steps.shape[0]),
        )
