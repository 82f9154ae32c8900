"""The training step shared by offline training and online finetuning.

:class:`Trainer` owns the model, AdamW with one parameter group for the U-Net and one for
the image encoder, the LR schedule (cosine with warmup, or constant), the EMA copy that
gets served, and the step counter. ``step(batch)`` does one optimisation step on a batch of
dataset items; ``checkpoint(version)`` packs everything (resume state included).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

import torch
from torch import nn

from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.policy.errors import CheckpointError
from robopocket_ros.policy.model import DiffusionModel
from robopocket_ros.policy.normalizer import Normalizer
from robopocket_ros.policy.policy import DiffusionPolicy, resolve_device
from robopocket_ros.training.errors import TrainingError

Schedule = Literal['cosine', 'constant']


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings; defaults are the RoboPocket paper's offline IL (docs/design.md).

    ``steps`` 0 means ``epochs`` passes over the dataset. Online finetuning uses
    ``schedule='constant'``, ``lr=1e-4``, ``encoder_lr=1e-5``, ``warmup_steps=0``.
    """

    steps: int = 0
    epochs: int = 600
    batch_size: int = 64
    lr: float = 3e-4
    encoder_lr: float = 3e-5
    betas: tuple[float, float] = (0.95, 0.999)
    eps: float = 1e-8
    weight_decay: float = 1e-6
    schedule: Schedule = 'cosine'
    warmup_steps: int = 500
    ema: bool = True
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    grad_clip: float = 0.0
    checkpoint_every: int = 1000
    seed: int = 0
    num_workers: int = 0
    validate_every: int = 0
    """Score the held-out validation loss every this many steps (0: never)."""
    patience: int = 0
    """Stop once this many validations in a row failed to lower the best validation loss
    by ``min_improvement`` (relative); 0: train all ``steps``."""
    min_improvement: float = 0.01

    def __post_init__(self) -> None:
        if self.validate_every < 0 or self.patience < 0 or self.min_improvement < 0:
            raise TrainingError('validate_every, patience and min_improvement must be ≥ 0')
        if self.patience and not self.validate_every:
            raise TrainingError('patience needs validate_every > 0')
        if self.schedule not in ('cosine', 'constant'):
            raise TrainingError(f"schedule {self.schedule!r} is not 'cosine' or 'constant'")
        if self.batch_size < 1 or self.steps < 0 or self.epochs < 1:
            raise TrainingError('batch_size and epochs must be positive, steps ≥ 0')
        if self.lr <= 0 or self.encoder_lr < 0:
            raise TrainingError('lr must be positive and encoder_lr ≥ 0')
        object.__setattr__(self, 'betas', tuple(float(b) for b in self.betas))

    def with_(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for the checkpoint's training state)."""
        data = asdict(self)
        data['betas'] = list(self.betas)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """From a YAML mapping (a subset of the fields)."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise TrainingError(f'unknown train config keys {sorted(unknown)}; known: '
                                f'{sorted(known)}')
        kwargs = dict(data)
        if 'betas' in kwargs:
            kwargs['betas'] = tuple(kwargs['betas'])
        return cls(**kwargs)


class EMA:
    """Exponential moving average of a model's weights (Diffusion Policy's EMAModel rule:
    decay = 1 - (1 + step)^-power, capped at ``max_decay``)."""

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999
                 ) -> None:
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power = power
        self.max_decay = max_decay
        self.updates = 0

    def decay(self) -> float:
        """The decay the next update uses."""
        return float(min(self.max_decay, max(0.0, 1.0 - (1.0 + self.updates) ** -self.power)))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Blend ``model``'s weights into the average."""
        d = self.decay()
        for ema_p, p in zip(self.model.parameters(), model.parameters(), strict=True):
            ema_p.mul_(d).add_(p.detach(), alpha=1.0 - d)
        for ema_b, b in zip(self.model.buffers(), model.buffers(), strict=True):
            ema_b.copy_(b)
        self.updates += 1


class Trainer:
    """One optimiser, two learning rates (U-Net, encoder), EMA, and a step counter."""

    def __init__(self, model: DiffusionModel, normalizer: Normalizer, config: TrainConfig,
                 total_steps: int, device: str | torch.device = 'auto') -> None:
        if normalizer.low_dim_size != model.config.low_dim_size:
            raise TrainingError(
                f'normaliser has {normalizer.low_dim_size} low-dim values, the model takes '
                f'{model.config.low_dim_size}')
        self.device = device if isinstance(device, torch.device) else resolve_device(device)
        self.model = model.to(self.device).train()
        self.normalizer = normalizer
        self.config = config
        self.total_steps = max(1, int(total_steps))
        groups: list[dict[str, Any]] = [
            {'params': model.denoiser_parameters(), 'lr': config.lr, 'name': 'unet'}]
        encoder_params = model.encoder_parameters()
        if encoder_params:
            groups.append({'params': encoder_params, 'lr': config.encoder_lr,
                           'name': 'encoder'})
        self.base_lrs = [float(g['lr']) for g in groups]
        self.optimizer = torch.optim.AdamW(groups, betas=config.betas, eps=config.eps,
                                           weight_decay=config.weight_decay)
        self.ema = EMA(model, config.ema_power, config.ema_max_decay) if config.ema else None
        self.step_count = 0
        self.losses: list[float] = []
        self.validation: list[tuple[int, float]] = []
        """(step, held-out validation loss) pairs, in step order."""
        self._generator = torch.Generator(device=self.device).manual_seed(config.seed)

    # -- learning rate -----------------------------------------------------------------------
    def lr_factor(self, step: int) -> float:
        """Multiplier of the base LRs at ``step``: linear warmup, then cosine to 0 (or 1)."""
        warmup = min(self.config.warmup_steps, self.total_steps // 10)
        if step < warmup:
            return (step + 1) / warmup
        if self.config.schedule == 'constant':
            return 1.0
        progress = min(1.0, (step - warmup) / max(1, self.total_steps - warmup))
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    def set_learning_rates(self, unet_lr: float, encoder_lr: float | None = None,
                           schedule: Schedule = 'constant') -> None:
        """New base LRs and schedule (online finetuning after offline training)."""
        lrs = [unet_lr] + ([encoder_lr if encoder_lr is not None else unet_lr * 0.1]
                           if len(self.base_lrs) > 1 else [])
        self.base_lrs = [float(v) for v in lrs]
        self.config = self.config.with_(schedule=schedule, warmup_steps=0, lr=unet_lr,
                                        encoder_lr=lrs[-1])

    def current_lrs(self) -> dict[str, float]:
        """The LR of each parameter group now."""
        return {str(g['name']): float(g['lr']) for g in self.optimizer.param_groups}

    # -- a step ------------------------------------------------------------------------------
    def prepare(self, batch: Mapping[str, torch.Tensor]
                ) -> tuple[torch.Tensor | None, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Move a batch of dataset items to the device and normalise it."""
        for key in ('low_dim', 'action', 'action_mask'):
            if key not in batch:
                raise TrainingError(f'batch lacks {key!r} (has {sorted(batch)})')
        image = None
        if self.model.encoder is not None:
            if 'image' not in batch:
                raise TrainingError('the policy takes an image but the batch has none')
            image = batch['image'].to(self.device, non_blocking=True)
        low = self.normalizer.normalize_low_dim(batch['low_dim'].to(self.device).float())
        action = self.normalizer.normalize_action(batch['action'].to(self.device).float())
        mask = batch['action_mask'].to(self.device).bool()
        return image, low, action, mask

    def step(self, batch: Mapping[str, torch.Tensor]) -> float:
        """One AdamW step on ``batch``; returns the (masked) loss before the step."""
        factor = self.lr_factor(self.step_count)
        for group, base in zip(self.optimizer.param_groups, self.base_lrs, strict=True):
            group['lr'] = base * factor
        image, low, action, mask = self.prepare(batch)
        self.model.train()
        loss = self.model.loss(image, low, action, mask, self._generator)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        if self.config.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip)
        self.optimizer.step()
        if self.ema is not None:
            self.ema.update(self.model)
        self.step_count += 1
        value = float(loss.detach())
        self.losses.append(value)
        return value

    # -- results -----------------------------------------------------------------------------
    def serving_model(self) -> DiffusionModel:
        """The weights to serve: the EMA copy if EMA is on, else the model itself."""
        return self.ema.model if self.ema is not None else self.model  # type: ignore[return-value]

    def policy(self, version: str | None = None) -> DiffusionPolicy:
        """A policy on a copy of the serving weights (training can go on meanwhile)."""
        model = copy.deepcopy(self.serving_model())
        return DiffusionPolicy(model, self.normalizer, version, self.device)

    def checkpoint(self, version: str, include_training: bool = True) -> Checkpoint:
        """Serving weights + config + normaliser, with the resume state if asked."""
        training = None
        if include_training:
            training = {
                'step': self.step_count,
                'total_steps': self.total_steps,
                'model': {k: v.detach().cpu().clone() for k, v in
                          self.model.state_dict().items()},
                'optimizer': self.optimizer.state_dict(),
                'ema_updates': self.ema.updates if self.ema is not None else 0,
                'losses': list(self.losses),
                'validation': [list(point) for point in self.validation],
                'rng': self._generator.get_state(),
                'train_config': self.config.to_dict(),
            }
        state = {k: v.detach().cpu().clone() for k, v in
                 self.serving_model().state_dict().items()}
        return Checkpoint(self.model.config, self.normalizer, state, version,
                          training=training)

    @classmethod
    def resume(cls, checkpoint: Checkpoint, config: TrainConfig, total_steps: int,
               device: str | torch.device = 'auto') -> Trainer:
        """Continue from a checkpoint: weights, EMA, optimizer, step and loss history.

        A checkpoint without resume state (one sent to an inference node) starts a fresh
        optimizer from its serving weights (how online finetuning starts from a base).
        """
        model = DiffusionModel(checkpoint.config, load_pretrained=False)
        state = checkpoint.training
        raw = state['model'] if state else checkpoint.state_dict
        try:
            model.load_state_dict(raw, strict=True)
        except RuntimeError as exc:
            raise CheckpointError(f'checkpoint weights do not load: {exc}') from exc
        trainer = cls(model, checkpoint.normalizer, config, total_steps, device)
        if trainer.ema is not None:
            trainer.ema.model.load_state_dict(checkpoint.state_dict, strict=True)
        if state:
            try:
                trainer.optimizer.load_state_dict(state['optimizer'])
            except (ValueError, KeyError) as exc:
                raise TrainingError(f'cannot resume the optimizer: {exc}') from exc
            trainer.step_count = int(state['step'])
            trainer.losses = [float(v) for v in state.get('losses', [])]
            trainer.validation = [(int(s), float(v)) for s, v in state.get('validation', [])]
            if isinstance(state.get('rng'), torch.Tensor):
                trainer._generator.set_state(state['rng'])
            if trainer.ema is not None:
                trainer.ema.updates = int(state.get('ema_updates', trainer.step_count))
        return trainer
