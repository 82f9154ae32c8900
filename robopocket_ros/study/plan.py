"""What one ``robopocket study`` does: seeds, observation kinds, effort levels, sizes.

A study repeats the demo's arms (docs/demo.md) for every (observation kind, seed) with
more arms and more layouts: base, instant PI at effort B through the real nodes, extra
demos at k·B for each multiplier k, finetune only, offline PI (docs/study.md). Each seed is
scored on its own held-out layouts, every arm of a seed on the same ones.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, replace
from typing import Any, cast, get_args

from robopocket_ros.demo.plan import EVAL_SEED, MAX_SEED, TRAIN_SEED, DemoPlan, ObsKind
from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.study.errors import StudyError
from robopocket_ros.training.online import OnlineConfig

EVAL_BLOCK = 10_000
"""Evaluation layouts of the study's k-th seed: [eval_seed + k·EVAL_BLOCK, ... + layouts)."""
PREFERRED_OBS = ('object_map', 'state')
"""The default observation kinds, in this order, of those DemoPlan knows."""
DEVICES = ('cpu', 'cuda')


@dataclass(frozen=True)
class ArmPlan(DemoPlan):
    """The demo's plan of one (obs, seed) of a study (its own evaluation layouts from
    ``eval_first``) and the torch device of finetuning (the nodes get it as a parameter
    too)."""

    device: str = 'cpu'

    def online_config(self) -> OnlineConfig:
        """The demo's finetuning recipe on ``device``."""
        return replace(super().online_config(), device=self.device)


def _arm(plan: DemoPlan) -> ArmPlan:
    """A demo preset as an ArmPlan (evaluation block and device at their defaults)."""
    return ArmPlan(**asdict(plan))


def known_obs() -> tuple[str, ...]:
    """The observation kinds DemoPlan accepts."""
    return tuple(get_args(ObsKind))


def default_obs() -> tuple[str, ...]:
    """object_map and state (the kinds of those DemoPlan knows)."""
    return tuple(o for o in PREFERRED_OBS if o in known_obs()) or ('state',)


@dataclass(frozen=True)
class StudyPlan:
    """Everything that decides a study's results (its fingerprint guards resuming)."""

    arm: ArmPlan = field(default_factory=ArmPlan)
    """Sizes and recipes of every (obs, seed); its seed, obs and eval_first are set per unit."""
    seeds: int = 5
    seed_start: int = 0
    """The seeds are seed_start … seed_start + seeds − 1 (``--seed-start``)."""
    eval_seed: int = EVAL_SEED
    """Seed k-th of the study is scored on layouts from eval_seed + k · EVAL_BLOCK
    (``--eval-seed``)."""
    obs: tuple[str, ...] = field(default_factory=default_obs)
    multipliers: tuple[int, ...] = (1, 2, 4)
    """Extra-demo arms at k·E expert steps, E = max(B, the PI arm's saved expert steps)."""
    bootstrap_reps: int = 2000
    bootstrap_seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.seeds <= 10:
            raise StudyError(f'--seeds must be in 1..10, got {self.seeds}')
        if not 0 <= self.seed_start <= MAX_SEED + 1 - self.seeds:
            raise StudyError(f'--seed-start must be in 0..{MAX_SEED + 1 - self.seeds} for '
                             f'{self.seeds} seeds, got {self.seed_start}')
        last = self.eval_seed + (self.seeds - 1) * EVAL_BLOCK + self.arm.eval_episodes
        if self.eval_seed < 0 or last > TRAIN_SEED:
            raise StudyError(f'--eval-seed must be in 0..'
                             f'{TRAIN_SEED - last + self.eval_seed} for {self.seeds} seeds '
                             f'(evaluation layouts stay below the training layouts from '
                             f'{TRAIN_SEED}), got {self.eval_seed}')
        if not self.obs or len(set(self.obs)) != len(self.obs):
            raise StudyError(f'--obs needs distinct observation kinds, got {list(self.obs)}')
        for obs in self.obs:
            if obs not in known_obs():
                raise StudyError(f'--obs {obs!r} is not one of {list(known_obs())}')
        if 1 not in self.multipliers or 2 not in self.multipliers:
            raise StudyError('the multipliers must include 1 and 2 (the claims compare PI@B '
                             f'with demos@B and demos@2B), got {list(self.multipliers)}')
        if any(k < 1 for k in self.multipliers) or len(set(self.multipliers)) != len(
                self.multipliers):
            raise StudyError(f'multipliers must be distinct and ≥ 1: {list(self.multipliers)}')
        if self.arm.device not in DEVICES:
            raise StudyError(f'--device must be one of {list(DEVICES)}, got {self.arm.device!r}')
        if self.arm.eval_episodes > EVAL_BLOCK:
            raise StudyError(f'at most {EVAL_BLOCK} layouts per seed, got '
                             f'{self.arm.eval_episodes}')
        if self.bootstrap_reps < 100:
            raise StudyError(f'bootstrap_reps must be ≥ 100, got {self.bootstrap_reps}')

    @classmethod
    def default(cls, **changes: Any) -> StudyPlan:
        """The full study: the demo's default sizes, 200 layouts per arm and seed, 5 seeds
        (docs/study.md says how long it takes)."""
        return replace(cls(arm=_arm(DemoPlan.default(eval_episodes=200))), **changes)

    @classmethod
    def quick(cls, **changes: Any) -> StudyPlan:
        """The CI smoke run: one seed, state only, tiny sizes (scores near 0)."""
        arm = _arm(DemoPlan.quick(
            base_demos=12, streamed_demos=1, base_steps=120, eval_episodes=6, budget=60,
            finetune_steps=40, sync_every=20, phones=2, pi_max_steps=120, pi_timeout_s=120.0,
            trainer_timeout_s=180.0))
        return replace(cls(arm=arm, seeds=1, obs=('state',), bootstrap_reps=200), **changes)

    def with_device(self, device: str) -> StudyPlan:
        """The same study on ``device``."""
        return replace(self, arm=replace(self.arm, device=device))

    def with_pace(self, rate: float) -> StudyPlan:
        """The same study with its instant-PI rounds paced at ``rate`` (0: real time)."""
        try:
            return replace(self, arm=replace(self.arm, pace_rate=rate))
        except RobopocketError as exc:
            raise StudyError(str(exc)) from exc

    def arm_plan(self, obs: str, seed: int) -> ArmPlan:
        """The demo plan of one (obs, seed): its own layouts, its own evaluation block."""
        return replace(self.arm, obs=cast(ObsKind, obs), seed=seed,
                       eval_first=self.eval_seed + (seed - self.seed_start) * EVAL_BLOCK)

    def seed_list(self) -> list[int]:
        """The study's seeds, in order."""
        return list(range(self.seed_start, self.seed_start + self.seeds))

    def cells(self) -> list[tuple[str, int]]:
        """Every (obs, seed), in the order they run: seed by seed, so that a study cut
        short holds paired seeds of every obs."""
        return [(obs, seed) for seed in self.seed_list() for obs in self.obs]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``plan.json``, the report)."""
        doc = asdict(self)
        for key in ('seed', 'obs', 'eval_first'):     # set per unit
            doc['arm'].pop(key)
        doc['obs'] = list(self.obs)
        doc['multipliers'] = list(self.multipliers)
        return doc

    def fingerprint(self) -> str:
        """A hash of :meth:`to_dict`: equal plans, equal fingerprints."""
        text = json.dumps(self.to_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode('utf8')).hexdigest()[:16]
