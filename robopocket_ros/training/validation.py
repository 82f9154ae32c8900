"""Held-out validation during training: the loss on demos the policy never trains on, and
the error of the actions it samples for them.

A :class:`HeldOut` set is a fixed list of batches drawn once from a dataset of held-out
episodes. :func:`validation_loss` scores the serving (EMA) weights on it with the same
noise and timesteps every time, so two calls differ only because the weights did: the
curve of those calls is what says when training has converged (docs/learning.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from robopocket_ros.training.errors import TrainingError
from robopocket_ros.training.trainer import Trainer

Batch = Mapping[str, torch.Tensor]


@dataclass(frozen=True)
class HeldOut:
    """Fixed validation batches (evenly spaced samples of a held-out dataset)."""

    batches: tuple[Batch, ...]

    @property
    def samples(self) -> int:
        """How many samples the batches hold."""
        return sum(int(b['action'].shape[0]) for b in self.batches)

    @classmethod
    def of(cls, dataset: Dataset[Any], max_samples: int = 2048, batch_size: int = 256
           ) -> HeldOut:
        """Up to ``max_samples`` samples spread evenly over ``dataset``, in batches."""
        size = len(dataset)  # type: ignore[arg-type]
        if size == 0:
            raise TrainingError('the held-out dataset has no samples')
        picked = np.unique(np.linspace(0, size - 1, min(size, max_samples)).round().astype(int))
        batches = []
        for start in range(0, picked.size, batch_size):
            items = [dataset[int(i)] for i in picked[start:start + batch_size]]
            batches.append({key: torch.stack([item[key] for item in items])
                            for key in items[0]})
        return cls(tuple(batches))


@dataclass(frozen=True)
class ActionError:
    """How far sampled action chunks lie from the held-out demos' own (masked steps only)."""

    position_m: float
    """Mean distance between predicted and demonstrated TCP positions (m)."""
    width_m: float
    """Mean absolute error of the commanded gripper width (m)."""
    grip_agreement: float
    """Share of steps where the prediction and the demo agree on closed vs open."""


@torch.no_grad()
def validation_loss(trainer: Trainer, held_out: HeldOut, seed: int = 0) -> float:
    """Mean masked diffusion loss of the serving weights on ``held_out`` (fixed noise)."""
    model = trainer.serving_model()
    was_training = model.training
    model.eval()
    generator = torch.Generator(device=trainer.device).manual_seed(seed)
    total = 0.0
    weight = 0
    try:
        for batch in held_out.batches:
            image, low, action, mask = trainer.prepare(batch)
            n = int(action.shape[0])
            total += float(model.loss(image, low, action, mask, generator)) * n
            weight += n
    finally:
        model.train(was_training)
    return total / max(1, weight)


@torch.no_grad()
def action_error(trainer: Trainer, held_out: HeldOut, grip_threshold: float,
                 seed: int = 0) -> ActionError:
    """Sample one chunk per held-out observation (DDIM, the serving weights) and compare it
    with the demo's chunk; ``grip_threshold`` is the width command below which the gripper
    closes."""
    model = trainer.serving_model()
    generator = torch.Generator(device=trainer.device).manual_seed(seed)
    position, width, agree, steps = 0.0, 0.0, 0.0, 0
    for batch in held_out.batches:
        image, low, _, _ = trainer.prepare(batch)
        sampled = trainer.normalizer.unnormalize_action(
            model.sample(model.condition(image, low), generator)).cpu()
        truth = batch['action'].float()
        keep = batch['action_mask'].bool()
        diff = sampled[keep] - truth[keep]
        position += float(diff[:, :3].norm(dim=-1).sum())
        width += float(diff[:, 9].abs().sum())
        agree += float(((sampled[keep][:, 9] < grip_threshold)
                        == (truth[keep][:, 9] < grip_threshold)).float().sum())
        steps += int(keep.sum())
    steps = max(1, steps)
    return ActionError(position / steps, width / steps, agree / steps)


def flattened_at(curve: Sequence[tuple[int, float]], tolerance: float = 0.02) -> int:
    """The first step whose validation loss is within ``tolerance`` (relative) of the
    curve's minimum: where the curve has flattened."""
    if not curve:
        raise TrainingError('no validation points')
    best = min(loss for _, loss in curve)
    return next(step for step, loss in curve if loss <= best * (1.0 + tolerance))
