"""Online finetuning for instant policy iteration (docs/training.md, docs/design.md).

An :class:`OnlineFinetuner` starts from a base checkpoint and keeps training while
correction episodes arrive. Every batch mixes offline demos and online corrections
(``online_fraction`` of it from the corrections, half by default) at a constant LR; every
``sync_every`` steps it saves a checkpoint with its resume state and hands the model to a
``publish`` callback (the trainer node sends it to the inference nodes). While there are no
corrections it sleeps on an event: no busy loop.

Only episodes with status ``complete`` (and of ``task``, ``outcome`` and ``tags`` when set,
judged when an episode joins a pool) are used; :class:`~robopocket_ros.dataset.reading.samples.
SampleDataset` drops every window that touches an invalid frame and masks the action steps
that run past an episode's end. After a restart (``state_dir`` holds ``latest.ckpt`` and
``online_state.json``) training resumes from the last published model, step and data.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from robopocket_ros.dataset import DataRoot, DatasetError, EpisodeRecord
from robopocket_ros.dataset.catalogue.root import NO_OUTCOME
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.domain.events import OUTCOMES
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.policy.errors import CheckpointError
from robopocket_ros.training.errors import TrainingError
from robopocket_ros.training.offline import version_name
from robopocket_ros.training.trainer import TrainConfig, Trainer
from robopocket_ros.training.yielding import InferenceGate
from robopocket_ros.util.atomic import remove_partial_writes, write_atomic
from robopocket_ros.util.config_meta import setting

LOG = logging.getLogger(__name__)

STATE_FILE = 'online_state.json'
LATEST_CHECKPOINT = 'latest.ckpt'
_ENDLESS = 10**9
ANNOUNCEMENTS_KEPT = 256
"""Announced episodes whose pickup is still timed (an announcement of an episode the
trainer never trains on costs no more than this)."""


@dataclass(frozen=True)
class OnlineConfig:
    """Online finetuning settings; defaults are the RoboPocket paper's instant PI."""

    batch_size: int = setting(32, 'samples per finetuning batch', range=(2, 4096))
    online_fraction: float = setting(
        0.5, 'share of each batch drawn from online corrections (the rest: demos)',
        range=(0.01, 1.0))
    lr: float = setting(1e-4, 'constant learning rate of the U-Net', range=(0.0, 1.0))
    encoder_lr: float = setting(1e-5, 'constant learning rate of the image encoder',
                                range=(0.0, 1.0))
    sync_every: int = setting(100, 'publish new weights every this many steps',
                              range=(1, 1000000))
    sync_after_new: int = setting(
        10, 'after a new correction joins the pool, publish once this many steps trained '
        'on it (then every sync_every again); 0: only every sync_every', range=(0, 1000000))
    seed: int = setting(0, 'seed of the batch sampler', range=(0, 2**31 - 1))
    rescan_s: float = setting(10.0, 'how often to rescan the dataset index (s)',
                              range=(0.1, 3600.0))
    task: str = setting('', 'train only on episodes of this task; empty: all tasks')
    outcome: str = setting('', 'train only on episodes labelled with this outcome (success, '
                           'failure; none: unlabelled ones); empty: any')
    tags: tuple[str, ...] = setting((), 'train only on episodes carrying all of these tags; '
                                    'empty: any')
    device: str = setting('cpu', 'torch device: cpu, cuda or auto')
    max_steps: int = setting(
        0, 'stop finetuning at this step (after publishing it); 0: never', range=(0, 10**9))
    yield_to_inference: bool = setting(
        False, 'pause between steps while an inference node runs or holds queries '
        '(/inference/busy): foresight first')
    yield_max_s: float = setting(0.5, 'longest pause before the next step while inference '
                                 'stays busy, so training never starves (s)',
                                 range=(0.0, 60.0))

    def __post_init__(self) -> None:
        if self.batch_size < 2:
            raise TrainingError(f'batch_size must be ≥ 2, got {self.batch_size}')
        if not 0.0 < self.online_fraction <= 1.0:
            raise TrainingError(f'online_fraction must be in (0, 1], got {self.online_fraction}')
        if self.sync_every < 1:
            raise TrainingError(f'sync_every must be ≥ 1, got {self.sync_every}')
        if self.yield_max_s < 0:
            raise TrainingError(f'yield_max_s must be ≥ 0, got {self.yield_max_s}')
        if self.outcome not in ('', NO_OUTCOME, *OUTCOMES):
            raise TrainingError(f'outcome must be empty, {NO_OUTCOME!r} or one of '
                                f'{list(OUTCOMES)}, got {self.outcome!r}')

    def train_config(self) -> TrainConfig:
        """The optimiser settings: constant LR, no warmup, the base's EMA rule."""
        return TrainConfig(batch_size=self.batch_size, lr=self.lr, encoder_lr=self.encoder_lr,
                           schedule='constant', warmup_steps=0, seed=self.seed)


@dataclass
class OnlineStatus:
    """What the trainer reports (JSON on ``/trainer/status``)."""

    state: str = 'starting'
    step: int = 0
    loss: float | None = None
    version: str | None = None
    published: int = 0
    scans: int = 0
    """Dataset index scans so far (an idle trainer adds one per ``rescan_s``)."""
    started_from: str | None = None
    """The version this process started from: the base, or its own last saved model."""
    resumed: bool = False
    """Whether it resumed from its own saved state (after a restart)."""
    demos: int = 0
    corrections: int = 0
    demo_samples: int = 0
    correction_samples: int = 0
    last_batch: dict[str, int] = field(default_factory=dict)
    """Samples per correction episode in the last batch."""
    drawn: dict[str, int] = field(default_factory=dict)
    """Samples drawn so far from each correction episode."""
    picked_up: dict[str, int] = field(default_factory=dict)
    """The step at which each correction episode joined the pool: every model published
    at a later step has trained on it."""
    pickup_s: dict[str, float] = field(default_factory=dict)
    """Seconds from each announced correction's announcement to the first batch that held
    samples of it (the dataset scan, the pool's loading and the step then in progress)."""
    yields: int = 0
    """Pauses before a step because an inference node was busy."""
    yielded_s: float = 0.0
    """Seconds paused so in all."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


class EpisodePool:
    """The training samples of a growing set of episodes, stacked for fast batch indexing."""

    def __init__(self, checkpoint: Checkpoint) -> None:
        self._spec = checkpoint.config.observation
        self._horizon = checkpoint.config.pred_horizon
        self._extras_dims = dict(checkpoint.config.extras_dims)
        self.episode_ids: list[str] = []
        self._arrays: dict[str, npt.NDArray[Any]] = {}
        self._owner: npt.NDArray[np.int32] = np.zeros(0, np.int32)

    def __len__(self) -> int:
        return int(self._owner.shape[0])

    def add(self, record: EpisodeRecord) -> int:
        """Add one finished episode's samples; returns how many it gave."""
        dataset = SampleDataset([record], self._spec, self._horizon)
        if not len(dataset):            # known, but nothing to stack (its arrays are empty)
            self.episode_ids.append(record.meta.episode_id)
            return 0
        for name, dim in dataset.extras_dims.items():
            if name in self._spec.extras and self._extras_dims.get(name, dim) != dim:
                raise DatasetError(f'episode {record.meta.episode_id}: extras {name!r} has '
                                   f'{dim} values, the policy takes {self._extras_dims[name]}')
        parts = {'low_dim': dataset.low_dim, 'action': dataset.action,
                 'action_mask': dataset.action_mask}
        if dataset.image is not None:
            parts['image'] = dataset.image
        for key, value in parts.items():
            self._arrays[key] = (np.concatenate([self._arrays[key], value])
                                 if key in self._arrays else value)
        index = len(self.episode_ids)
        self.episode_ids.append(record.meta.episode_id)
        self._owner = np.concatenate([self._owner, np.full(len(dataset), index, np.int32)])
        return len(dataset)

    def draw(self, rng: np.random.Generator, count: int
             ) -> tuple[dict[str, npt.NDArray[Any]], Counter[str]]:
        """``count`` random samples (with replacement) and how many came from each episode."""
        rows = rng.integers(0, len(self), size=count)
        batch = {key: value[rows] for key, value in self._arrays.items()}
        owners = Counter(self.episode_ids[i] for i in self._owner[rows].tolist())
        return batch, owners


def _collate(parts: Iterable[dict[str, npt.NDArray[Any]]]) -> dict[str, torch.Tensor]:
    chunks = [p for p in parts if p]
    keys = chunks[0].keys()
    return {k: torch.from_numpy(np.concatenate([c[k] for c in chunks])) for k in keys}


class MixedBatches:
    """Batches drawn from two pools: ``online_fraction`` from the new data, the rest from the
    offline demos (all from whichever pool is the only one with samples)."""

    def __init__(self, checkpoint: Checkpoint, batch_size: int, online_fraction: float,
                 seed: int) -> None:
        self.demos = EpisodePool(checkpoint)
        self.online = EpisodePool(checkpoint)
        self.batch_size = batch_size
        self.online_fraction = online_fraction
        self._rng = np.random.default_rng(seed)

    def batch(self) -> tuple[dict[str, torch.Tensor], Counter[str]]:
        """One batch and how many of its samples came from each online episode."""
        size = self.batch_size
        if not len(self.online):
            if not len(self.demos):
                raise TrainingError('no samples to train on')
            part, _ = self.demos.draw(self._rng, size)
            return _collate([part]), Counter()
        online = size if not len(self.demos) else max(1, round(size * self.online_fraction))
        online_part, owners = self.online.draw(self._rng, online)
        parts = [online_part]
        if size - online:
            parts.append(self.demos.draw(self._rng, size - online)[0])
        return _collate(parts), owners


def finetuning_trainer(start: Checkpoint, config: OnlineConfig, fresh: bool) -> Trainer:
    """A Trainer continuing ``start`` at a constant LR; ``fresh`` restarts its EMA warm-up,
    so new data reaches the served weights in tens of steps instead of the thousands a long
    offline run's decay would take."""
    trainer = Trainer.resume(start, config.train_config(), _ENDLESS, config.device)
    trainer.set_learning_rates(config.lr, config.encoder_lr, 'constant')
    if fresh and trainer.ema is not None:
        trainer.ema.updates = 0
    return trainer


def finetune(base: Checkpoint, demos: Iterable[EpisodeRecord], additions: Iterable[EpisodeRecord],
             steps: int, config: OnlineConfig, version: str) -> tuple[Checkpoint, list[float]]:
    """Finetune ``base`` for ``steps`` on demos + additions mixed as the online trainer does
    (no additions: on the demos alone); returns the checkpoint and the losses."""
    trainer = finetuning_trainer(base, config, fresh=True)
    batches = MixedBatches(base, config.batch_size, config.online_fraction, config.seed)
    for record in demos:
        batches.demos.add(record)
    for record in additions:
        batches.online.add(record)
    for _ in range(steps):
        trainer.step(batches.batch()[0])
    return trainer.checkpoint(version, include_training=False), list(trainer.losses)


class OnlineFinetuner:
    """Continuous finetuning from a base checkpoint on demos + arriving corrections."""

    def __init__(
        self,
        data_root: Path | str,
        base_checkpoint: Path | str,
        state_dir: Path | str,
        config: OnlineConfig,
        publish: Callable[[Checkpoint], None],
        gate: InferenceGate | None = None,
    ) -> None:
        self.root = DataRoot(data_root)
        self.gate = gate
        """Busy reports of the inference nodes; with ``yield_to_inference`` each step waits
        for them to be idle (at most ``yield_max_s``)."""
        self.state_dir = Path(state_dir)
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.config = config
        self._publish = publish
        self._wake = threading.Event()
        self._refused: set[str] = set()
        self._announced: OrderedDict[str, float] = OrderedDict()
        """Announcement times of episodes not yet drawn in a batch (monotonic seconds)."""
        self._announced_lock = threading.Lock()
        self.status = OnlineStatus()
        start, resumed = self._starting_checkpoint(Path(base_checkpoint))
        self.trainer = finetuning_trainer(start, config, fresh=not resumed)
        self.model = start
        self._synced_step = self.trainer.step_count
        self._early_sync: int | None = None
        """The step at which a model trained on the newest correction is published."""
        self.batches = MixedBatches(start, config.batch_size, config.online_fraction,
                                    config.seed)
        self.demos = self.batches.demos
        self.corrections = self.batches.online
        self.status.version = start.version
        self.status.started_from = start.version
        self.status.resumed = resumed
        self.status.step = self.trainer.step_count
        if resumed:
            LOG.info('resumed online finetuning at step %d, version %s',
                     self.trainer.step_count, start.version)

    # -- start-up ---------------------------------------------------------------------------

    def _starting_checkpoint(self, base: Path) -> tuple[Checkpoint, bool]:
        latest = self.state_dir / LATEST_CHECKPOINT
        for leftover in remove_partial_writes(latest):  # a save cut off by a kill
            LOG.warning('removed %s, a checkpoint save that did not finish', leftover.name)
        if latest.is_file():
            try:
                return Checkpoint.load(latest), True
            except CheckpointError as exc:
                LOG.error('cannot resume from %s (%s): starting again from %s',
                          latest, exc, base)
        return Checkpoint.load(base), False

    # -- data -------------------------------------------------------------------------------

    def notify(self, episode_id: str | None = None) -> None:
        """A finished episode was announced (thread-safe): look at the dataset now. The
        first announcement of ``episode_id`` starts its ``pickup_s`` clock."""
        with self._announced_lock:
            if episode_id is not None and episode_id not in self._announced:
                self._announced[episode_id] = time.monotonic()
                while len(self._announced) > ANNOUNCEMENTS_KEPT:
                    self._announced.popitem(last=False)
        self._wake.set()

    def ingest(self) -> int:
        """Add every finished episode not yet in a pool; returns how many were added."""
        self.status.scans += 1
        known = set(self.demos.episode_ids) | set(self.corrections.episode_ids) | self._refused
        added = 0
        for record in self.root.episodes(status='complete', task=self.config.task or None,
                                         outcome=self.config.outcome or None,
                                         tags=self.config.tags):
            episode_id = record.meta.episode_id
            if episode_id in known:
                continue
            pool = self.corrections if record.meta.kind == 'correction' else self.demos
            try:
                samples = pool.add(record)
            except (RobopocketError, ValueError) as exc:  # ours, or numpy on odd data
                LOG.error('not training on episode %s: %s', episode_id, exc)
                self._refused.add(episode_id)      # reported once, not at every rescan
                continue
            added += 1
            if pool is self.corrections:
                self.status.picked_up[episode_id] = self.trainer.step_count
                if self.config.sync_after_new:
                    due = self.trainer.step_count + self.config.sync_after_new
                    self._early_sync = min(due, self._early_sync or due)
            LOG.info('picked up %s %s: %d samples', record.meta.kind, episode_id, samples)
        self.status.demos = len(self.demos.episode_ids)
        self.status.corrections = len(self.corrections.episode_ids)
        self.status.demo_samples = len(self.demos)
        self.status.correction_samples = len(self.corrections)
        return added

    # -- training ---------------------------------------------------------------------------

    def train_step(self) -> float:
        """One finetuning step; publishes a model every ``sync_every`` steps."""
        batch, owners = self.batches.batch()
        drawn_at = time.monotonic()
        loss = self.trainer.step(batch)
        self.status.step = self.trainer.step_count
        self.status.loss = loss
        self.status.last_batch = dict(owners)
        for episode_id, count in owners.items():
            self.status.drawn[episode_id] = self.status.drawn.get(episode_id, 0) + count
            with self._announced_lock:
                announced = self._announced.pop(episode_id, None)
            if announced is not None:
                self.status.pickup_s[episode_id] = round(drawn_at - announced, 3)
        step = self.trainer.step_count
        if step % self.config.sync_every == 0 or (
                self._early_sync is not None and step >= self._early_sync):
            self._early_sync = None
            self.sync()
        return loss

    def sync(self) -> Checkpoint:
        """Save the current model with its resume state, then publish it."""
        checkpoint = self.trainer.checkpoint(version_name('online', self.trainer.step_count))
        checkpoint.save(self.state_dir / LATEST_CHECKPOINT)
        write_atomic(self.state_dir / STATE_FILE, json.dumps({
            'version': checkpoint.version, 'step': self.trainer.step_count,
            'episodes': self.demos.episode_ids + self.corrections.episode_ids,
            'picked_up': self.status.picked_up,
            'pickup_s': self.status.pickup_s,
            'saved_ns': time.time_ns(),
        }, indent=1))
        self.model = checkpoint
        self._synced_step = self.trainer.step_count
        self.status.version = checkpoint.version
        self.status.published += 1
        self._publish(checkpoint)
        return checkpoint

    def run(self, stop: threading.Event) -> None:
        """Train until ``stop`` is set, idling without a busy loop while there is no data."""
        self._publish(self.model)
        self.ingest()
        last_scan = time.monotonic()
        while not stop.is_set():
            if self.config.max_steps and self.trainer.step_count >= self.config.max_steps:
                if self._synced_step != self.trainer.step_count:
                    self.sync()
                self.status.state = 'finished'
                stop.wait(self.config.rescan_s)
                continue
            due = time.monotonic() - last_scan >= self.config.rescan_s
            if self._wake.is_set() or due:
                self._wake.clear()
                self.ingest()
                last_scan = time.monotonic()
            if not len(self.corrections):
                self.status.state = 'waiting_for_corrections'
                self._wake.wait(timeout=self.config.rescan_s)
                continue
            self._yield()
            self.status.state = 'training'
            self.train_step()
        self.status.state = 'stopped'

    def _yield(self) -> None:
        """Wait while an inference node is busy (bounded by ``yield_max_s``)."""
        if self.gate is None or not self.config.yield_to_inference or not self.gate.busy:
            return
        began = time.monotonic()    # the pause counts from here: inference may go idle
        self.status.state = 'yielding'  # before this thread reaches the wait
        self.status.yields += 1
        self.gate.wait_idle(self.config.yield_max_s)
        self.status.yielded_s = round(self.status.yielded_s + time.monotonic() - began, 6)

    def wake(self) -> None:
        """Interrupt an idle wait (used when stopping)."""
        self._wake.set()
