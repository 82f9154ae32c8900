"""Synthetic policy data for tests: items shaped like the dataset's SampleDataset items."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import Dataset

from robopocket_ros.domain.observation import Observation, ObservationSpec
from robopocket_ros.policy import Checkpoint, DiffusionModel, Normalizer, PolicyConfig
from robopocket_ros.policy.config import EncoderConfig
from robopocket_ros.wire.topics import GRIPPER_STROKE_M

HORIZON = 16
RAMP = (np.arange(1, HORIZON + 1) / HORIZON).astype(np.float32)
IDENTITY_R6D = np.array([1, 0, 0, 0, 1, 0], dtype=np.float32)
GOAL_SPEC = ObservationSpec(image_size=None, tcp_pose=False, gripper=False, extras=('goal',))


def target_actions(goal: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """The known function: a straight line from the TCP to ``goal`` (N, 3) in 16 steps, no
    rotation, gripper width 0.04 + 0.2·goal_x."""
    n = goal.shape[0]
    act = np.zeros((n, HORIZON, 10), dtype=np.float32)
    act[:, :, :3] = goal[:, None, :] * RAMP[None, :, None]
    act[:, :, 3:9] = IDENTITY_R6D
    act[:, :, 9] = 0.04 + 0.2 * goal[:, None, 0]
    return act


class GoalDataset(Dataset[dict[str, torch.Tensor]]):
    """Items whose action is :func:`target_actions` of the observed goal; each window is cut
    at a random length (an episode end) and the steps past it hold garbage, masked out."""

    def __init__(self, n: int = 512, seed: int = 0, image_size: int | None = None) -> None:
        rng = np.random.default_rng(seed)
        self.goal = rng.uniform(-0.1, 0.1, (n, 3)).astype(np.float32)
        self.action = target_actions(self.goal)
        self.mask = np.ones((n, HORIZON), dtype=bool)
        for i, cut in enumerate(rng.integers(8, HORIZON + 1, n)):
            self.mask[i, cut:] = False
            self.action[i, cut:, :3] = 5.0
        self.image = None
        if image_size is not None:
            self.image = rng.integers(0, 256, (n, 3, image_size, image_size), dtype=np.uint8)

    def __len__(self) -> int:
        return int(self.goal.shape[0])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        item = {'low_dim': torch.from_numpy(self.goal[i]),
                'action': torch.from_numpy(self.action[i]),
                'action_mask': torch.from_numpy(self.mask[i])}
        if self.image is not None:
            item['image'] = torch.from_numpy(self.image[i])
        return item

    def normalizer(self) -> Normalizer:
        """Fitted on the valid (unmasked) action steps only, as the dataset's stats are."""
        return Normalizer.from_arrays(self.action[self.mask], self.goal)


def goal_config(**changes: Any) -> PolicyConfig:
    """A small low-dim policy over the goal extras."""
    base = PolicyConfig(observation=GOAL_SPEC, extras_dims={'goal': 3}, down_dims=(32, 64),
                        step_embed_dim=32)
    return base.with_(**changes)


def goal_checkpoint(version: str, goal_dim: int = 3) -> Checkpoint:
    """An untrained goal_config checkpoint whose goal extras stream has ``goal_dim`` values."""
    cfg = goal_config(extras_dims={'goal': goal_dim})
    norm = Normalizer.fit(np.r_[np.full(9, -1.0), 0.0], np.r_[np.ones(9), GRIPPER_STROKE_M],
                          np.zeros(goal_dim), np.ones(goal_dim))
    return Checkpoint(cfg, norm, tiny_model(cfg).state_dict(), version)


def tiny_image_config(**changes: Any) -> PolicyConfig:
    """A tiny image + TCP + gripper policy (32 px, two small encoder stages)."""
    base = PolicyConfig(observation=ObservationSpec(image_size=32),
                        encoder=EncoderConfig(widths=(8, 16), blocks=(1, 1), groups=4),
                        down_dims=(16, 32), step_embed_dim=16, n_groups=4)
    return base.with_(**changes)


def tiny_image_normalizer() -> Normalizer:
    """Unit statistics for :func:`tiny_image_config` (10 low-dim values); widths 0–0.085 m."""
    low, high = -np.ones(10), np.ones(10)
    low[9], high[9] = 0.0, 0.085
    return Normalizer.fit(low, high, np.zeros(10), np.ones(10))


def tiny_model(config: PolicyConfig, seed: int = 0) -> DiffusionModel:
    """A freshly initialised model with fixed weights."""
    torch.manual_seed(seed)
    return DiffusionModel(config)


def tiny_pose_checkpoint(version: str) -> Checkpoint:
    """An untrained tiny TCP pose + gripper policy (no image): what a phone without images
    is served by, in the multi-host tests and bench."""
    config = tiny_image_config(observation=ObservationSpec(image_size=None))
    return Checkpoint(config, tiny_image_normalizer(), tiny_model(config).state_dict(), version)


def random_observations(config: PolicyConfig, n: int, seed: int = 0) -> list[Observation]:
    """``n`` random observations of ``config``'s shape (uint8 images, normal low-dim)."""
    rng = np.random.default_rng(seed)
    size = config.observation.image_size
    return [Observation(
        image=None if size is None else rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
        low_dim=rng.standard_normal(config.low_dim_size).astype(np.float32))
        for _ in range(n)]
