"""Offline imitation learning: a dataset of samples in, one checkpoint file out.

:func:`train` runs the loop over any torch dataset of sample items (``low_dim``,
``image``, ``action``, ``action_mask``): progress bar, periodic checkpoints, loss-curve PNG,
resume. :func:`train_data_root` builds that dataset from the episodes under a DATA_ROOT.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.policy.config import PolicyConfig
from robopocket_ros.policy.model import DiffusionModel
from robopocket_ros.policy.normalizer import Normalizer
from robopocket_ros.training.errors import TrainingError
from robopocket_ros.training.trainer import TrainConfig, Trainer
from robopocket_ros.training.validation import HeldOut, validation_loss

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainResult:
    """What a training run left behind."""

    checkpoint: Path
    loss_plot: Path
    steps: int
    final_loss: float
    version: str
    interrupted: bool = False
    validation: tuple[tuple[int, float], ...] = ()
    """(step, held-out validation loss) of every validation."""
    converged: bool = False
    """Stopped before ``steps`` because the validation loss stopped falling."""


DIMS_FROM_DATA = 0
"""An extras length a config left out: :func:`train_data_root` reads it from the data."""


def load_config(path: str | Path | None) -> tuple[PolicyConfig | None, TrainConfig]:
    """``policy:`` and ``train:`` sections of a YAML file (either may be left out; no
    ``policy:`` gives None: :func:`train_data_root` then chooses the observation from the
    data; an extras stream without a length in ``extras_dims`` gets
    :data:`DIMS_FROM_DATA`)."""
    if path is None:
        return None, TrainConfig()
    import yaml

    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding='utf8')) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise TrainingError(f'cannot read training config {p}: {exc}') from exc
    if not isinstance(doc, dict) or set(doc) - {'policy', 'train'}:
        raise TrainingError(f'{p} must be a mapping with sections policy: and train: only')
    policy = doc.get('policy')
    if policy is None:
        return None, TrainConfig.from_dict(doc.get('train') or {})
    if not isinstance(policy, dict):
        raise TrainingError(f'{p}: policy: must be a mapping')
    observation = policy.get('observation') or {}
    named = observation.get('extras') or [] if isinstance(observation, dict) else []
    given = policy.get('extras_dims') or {}
    if not isinstance(given, dict) or not isinstance(named, list):
        raise TrainingError(f'{p}: policy.extras_dims must be a mapping and '
                            'policy.observation.extras a list')
    dims = {**{str(name): DIMS_FROM_DATA for name in named}, **given}
    return (PolicyConfig.from_dict({**policy, 'extras_dims': dims}),
            TrainConfig.from_dict(doc.get('train') or {}))


def version_name(prefix: str, step: int, when_ns: int | None = None) -> str:
    """A checkpoint version: ``<prefix>-<UTC time>-s<step>``."""
    stamp = time.strftime('%Y%m%dT%H%M%SZ', time.gmtime((when_ns or time.time_ns()) / 1e9))
    return f'{prefix}-{stamp}-s{step}'


def loss_plot_path(checkpoint: Path) -> Path:
    """Where the loss curve of a checkpoint goes: next to it, ``<name>.loss.png``."""
    return checkpoint.with_name(checkpoint.stem + '.loss.png')


def plot_losses(losses: list[float], path: Path, title: str = 'training loss',
                validation: Sequence[tuple[int, float]] = ()) -> Path:
    """Write the loss curve (raw and moving average, log scale) and the held-out
    validation loss, if any, as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    if losses:
        steps = np.arange(1, len(losses) + 1)
        ax.plot(steps, losses, lw=0.5, alpha=0.4, label='loss')
        window = max(1, min(200, len(losses) // 20))
        smooth = np.convolve(losses, np.ones(window) / window, mode='valid')
        ax.plot(steps[window - 1:], smooth, lw=1.5, label=f'mean of {window}')
        if validation:
            ax.plot([s for s, _ in validation], [v for _, v in validation], 'o-', lw=1.5,
                    ms=3, label='held-out validation')
        if min(losses) > 0:
            ax.set_yscale('log')
        ax.legend()
    ax.set_xlabel('step')
    ax.set_ylabel('masked MSE (normalised)')
    ax.set_title(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(str(path))
    return path


def stalled(curve: Sequence[tuple[int, float]], patience: int, min_improvement: float
            ) -> bool:
    """Whether the last ``patience`` validations all failed to lower the best loss before
    them by ``min_improvement`` (relative)."""
    best, best_at = math.inf, -1
    for i, (_, loss) in enumerate(curve):
        if loss < best * (1.0 - min_improvement):
            best, best_at = loss, i
    return patience > 0 and len(curve) - 1 - best_at >= patience


def _batches(dataset: Dataset[Any], batch_size: int, seed: int, num_workers: int
             ) -> Iterator[Mapping[str, torch.Tensor]]:
    generator = torch.Generator().manual_seed(seed)
    size = len(dataset)  # type: ignore[arg-type]
    loader = DataLoader(dataset, batch_size=min(batch_size, size), shuffle=True,
                        drop_last=True, generator=generator, num_workers=num_workers)
    while True:
        yield from loader


def train(
    dataset: Dataset[Any],
    normalizer: Normalizer,
    policy_config: PolicyConfig,
    train_config: TrainConfig,
    out: str | Path,
    *,
    resume: bool = False,
    device: str = 'auto',
    progress: bool = True,
    version_prefix: str = 'offline',
    on_checkpoint: Callable[[Checkpoint], None] | None = None,
    held_out: HeldOut | None = None,
) -> TrainResult:
    """Train to ``train_config.steps`` (or its epochs) and write the checkpoint ``out``.

    With ``held_out`` and ``train_config.validate_every``, the validation loss is scored
    that often; with ``patience`` training stops once it has stopped falling.

    With ``resume`` and an existing ``out``, training continues from the step, weights, EMA
    and optimizer state saved there (the policy config comes from that file). Ctrl-C saves
    a checkpoint before returning, so a run can always be resumed.
    """
    size = len(dataset)  # type: ignore[arg-type]
    if size == 0:
        raise TrainingError('the dataset has no samples: record some episodes first')
    out_path = Path(out)
    total = train_config.steps or train_config.epochs * math.ceil(
        size / min(size, train_config.batch_size))
    if resume and out_path.exists():
        ckpt = Checkpoint.load(out_path)
        if ckpt.training is None:
            raise TrainingError(f'{out_path} holds no resume state (it was saved for serving);'
                                ' train into a new file instead')
        if ckpt.config.to_dict() != policy_config.to_dict():
            LOG.warning('resuming %s: its policy config wins over the one given', out_path)
        trainer = Trainer.resume(ckpt, train_config, total, device)
        LOG.info('resumed %s at step %d of %d', out_path, trainer.step_count, total)
    else:
        model = DiffusionModel(policy_config)
        trainer = Trainer(model, normalizer, train_config, total, device)
    plot = loss_plot_path(out_path)
    batches = _batches(dataset, train_config.batch_size, train_config.seed + trainer.step_count,
                       train_config.num_workers)

    def save() -> Checkpoint:
        ckpt = trainer.checkpoint(version_name(version_prefix, trainer.step_count))
        ckpt.save(out_path)
        plot_losses(trainer.losses, plot, f'{out_path.name}: {trainer.step_count} steps',
                    trainer.validation)
        if on_checkpoint is not None:
            on_checkpoint(ckpt)
        return ckpt

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=trainer.step_count, unit='step', dynamic_ncols=True)
    interrupted = converged = False
    last: Checkpoint | None = None
    every = train_config.validate_every if held_out is not None else 0
    try:
        while trainer.step_count < total and not converged:
            loss = trainer.step(next(batches))
            if held_out is not None and every and trainer.step_count % every == 0:
                trainer.validation.append(
                    (trainer.step_count, validation_loss(trainer, held_out)))
                converged = stalled(trainer.validation, train_config.patience,
                                    train_config.min_improvement)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f'{loss:.4f}', lr=f"{trainer.current_lrs()['unet']:.1e}",
                                val=f'{trainer.validation[-1][1]:.4f}' if trainer.validation
                                else '-')
            if train_config.checkpoint_every and (
                    trainer.step_count % train_config.checkpoint_every == 0):
                last = save()
    except KeyboardInterrupt:
        interrupted = True
        LOG.warning('interrupted at step %d: saving %s', trainer.step_count, out_path)
    finally:
        if bar is not None:
            bar.close()
    if last is None or last.training is None or last.training['step'] != trainer.step_count:
        last = save()
    final = float(np.mean(trainer.losses[-50:])) if trainer.losses else float('nan')
    if converged:
        LOG.info('validation loss stopped falling: stopped at step %d of %d',
                 trainer.step_count, total)
    return TrainResult(out_path, plot, trainer.step_count, final, last.version, interrupted,
                       tuple(trainer.validation), converged)


def train_data_root(
    data_root: str | Path,
    out: str | Path,
    policy_config: PolicyConfig | None,
    train_config: TrainConfig,
    *,
    resume: bool = False,
    device: str = 'auto',
    progress: bool = True,
    task: str | None = None,
    kind: str | None = None,
    include_incomplete: bool = False,
    outcome: str | None = None,
    tags: Sequence[str] = (),
    validation_root: str | Path | None = None,
) -> TrainResult:
    """Train on the finished episodes under ``data_root`` (optionally one task / kind /
    outcome, only those carrying every tag in ``tags``: the filters of DataRoot.episodes).

    Samples come from :class:`robopocket_ros.dataset.reading.samples.SampleDataset` (10 Hz, masked
    windows); the normaliser is fitted on its statistics; extras lengths come from the data.
    ``validation_root``: held-out episodes (the same filters) whose validation loss is
    scored every ``train_config.validate_every`` steps (see :func:`train`).
    ``policy_config`` None: the default policy on the observation the episodes carry
    (:func:`robopocket_ros.training.data_spec.observation_of`, logged in one line).
    """
    from robopocket_ros.dataset import DataRoot, DatasetError, EpisodeRecord
    from robopocket_ros.dataset.reading.samples import SampleDataset
    from robopocket_ros.training.data_spec import observation_of

    def selected(path: str | Path) -> list[EpisodeRecord]:
        root = DataRoot(path)
        if not root.root.is_dir():
            raise TrainingError(f'data root {root.root} does not exist')
        records = root.episodes(task=task, kind=kind, outcome=outcome, tags=tags,
                                status=None if include_incomplete else 'complete')
        if not records:
            raise TrainingError(f'no finished episodes under {root.root}'
                                + (f' for task {task!r}' if task else '')
                                + (f' of kind {kind!r}' if kind else '')
                                + (f' with outcome {outcome!r}' if outcome else '')
                                + (f' tagged {", ".join(tags)}' if tags else ''))
        return records

    def samples(records: list[EpisodeRecord]) -> SampleDataset:
        try:
            return SampleDataset(records, spec, base.pred_horizon, base.action_dt)
        except DatasetError as exc:
            raise TrainingError(f'cannot build training samples: {exc}') from exc

    records = selected(data_root)
    base = policy_config or PolicyConfig()
    spec = base.observation
    if policy_config is None:
        spec, line = observation_of(records, spec)
        LOG.info('%s', line)
    dataset = samples(records)
    try:
        stats = dataset.stats()
    except DatasetError as exc:
        raise TrainingError(f'cannot build training samples: {exc}') from exc
    held_out = None
    if validation_root is not None:
        try:
            held_out = HeldOut.of(samples(selected(validation_root)))
        except TrainingError as exc:
            raise TrainingError(f'validation data: {exc}') from exc
    dims = {name: dataset.extras_dims[name] for name in spec.extras}
    wrong = {name: (base.extras_dims[name], dim) for name, dim in dims.items()
             if base.extras_dims.get(name, DIMS_FROM_DATA) not in (DIMS_FROM_DATA, dim)}
    if wrong:
        raise TrainingError('extras_dims differ from the data (config, data): '
                            + ', '.join(f'{n} {a} vs {b}' for n, (a, b) in wrong.items())
                            + '; leave extras_dims out to read them from the data')
    config = base.with_(observation=spec, extras_dims=dims)
    LOG.info('%d samples from %d episodes (%d windows dropped as invalid, %d unobservable; '
             '%d episodes skipped, their devices do not fit the policy\'s arms)',
             len(dataset), len(dataset.episode_ids), dataset.dropped_invalid,
             dataset.dropped_unobservable, len(dataset.skipped))
    return train(dataset, Normalizer.from_stats(stats), config, train_config, out,
                 resume=resume, device=device, progress=progress, held_out=held_out)
