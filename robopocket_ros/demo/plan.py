"""What one ``robopocket demo`` run does: sizes, seeds and the training recipes.

The defaults are the simulation prototype's recipe (docs/design.md, docs/demo.md): a low-dim
diffusion policy (U-Net widths 32/64/128, clean-sample prediction, LR 1e-3 cosine, EMA)
trained on 150 expert demos, then every arm adds the same expert effort (``budget``
expert-controlled steps) and finetunes ``finetune_steps`` steps at a constant LR 3e-4 on
batches that are half base demos, half new data.

``obs`` picks the policy input: ``sim_state`` (privileged scene state; ``state`` is its
older name and stays its alias), ``perceived_state`` (what a colour detector on the wrist
camera could report), ``object_map`` (its detections remembered in the phone's world),
``object_map_relations`` (that map and what the phone reads off it: which block is in its
box, which between the fingers) or ``image`` (docs/simulation.md, *Observations*).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Literal, get_args

from robopocket_ros.demo.errors import DemoError
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.policy import PolicyConfig
from robopocket_ros.sim import (
    MAP_RELATIONS_DIM,
    MAP_RELATIONS_EXTRA,
    MAP_RELATIONS_SPEC,
    OBJECT_MAP_DIM,
    OBJECT_MAP_EXTRA,
    OBJECT_MAP_SPEC,
    PERCEIVED_STATE_DIM,
    PERCEIVED_STATE_EXTRA,
    PERCEIVED_STATE_SPEC,
    SIM_STATE_DIM,
    SIM_STATE_EXTRA,
    SIM_STATE_SPEC,
)
from robopocket_ros.training import TrainConfig
from robopocket_ros.training.online import OnlineConfig

ObsKind = Literal['state', 'sim_state', 'perceived_state', 'object_map', 'object_map_relations',
                  'image']
"""The policy inputs; ``state`` is an alias of ``sim_state``."""
OBS_KINDS: tuple[ObsKind, ...] = get_args(ObsKind)
EVAL_SEED = 1_000_000
"""First held-out evaluation layout by default (``robopocket eval``'s default range, the
demo's ``--eval-seed``); the same for every arm and every ``--seed``."""
TRAIN_SEED = 2_000_000
"""Training layouts start here; every evaluation layout lies below (and ≥ 0)."""
SEED_BLOCK = 100_000
"""Layout seeds of one ``--seed``: [TRAIN_SEED + seed * SEED_BLOCK, ... + SEED_BLOCK)."""
MAX_SEED = 999
PACE_RATE = 10.0
"""``--paced``'s default: training steps per second of collection (docs/demo.md)."""
PACED_TIMEOUT_S = 3600.0
"""The PI round's time limit in paced mode (the world waits for the trainer)."""
IMAGE_SPEC = ObservationSpec(image_size=96, tcp_pose=True, gripper=True, extras=())


@dataclass(frozen=True)
class DemoPlan:
    """Sizes of one run (``quick()`` and ``default()`` are the two CLI presets)."""

    seed: int = 0
    obs: ObsKind = 'state'
    eval_first: int = EVAL_SEED
    """First held-out evaluation layout (``--eval-seed``)."""
    base_demos: int = 150
    """Expert demos synthesised straight into the data root (images only for 'image')."""
    streamed_demos: int = 4
    """Expert demos recorded through the running system by simulated phones (with images)."""
    base_steps: int = 5000
    """Offline IL steps of the base policy: where the held-out validation loss of 150 demos
    flattens (docs/learning.md; it was 3000, still falling)."""
    eval_episodes: int = 50
    budget: int = 2200
    """Expert effort B every arm adds: expert-controlled control steps."""
    finetune_steps: int = 1100
    """F: finetuning steps of every arm (the trainer stops at base step + F)."""
    sync_every: int = 100
    phones: int = 4
    pi_max_steps: int = 400
    """Control steps (10 Hz, real time) before a PI episode is cut off."""
    finetune_lr: float = 3e-4
    finetune_batch: int = 64
    base_threads: int = 2
    """Torch threads for the in-process base training (nothing else runs then)."""
    pi_timeout_s: float = 600.0
    """Give up collecting corrections after this long (the report says so)."""
    trainer_timeout_s: float = 600.0
    """How long to wait for the trainer to reach its last step after the PI round."""
    pace_rate: float = 0.0
    """Paced mode (``--paced``): the trainer's steps per second of collection the simulated
    operators wait for (0: real time, the default; docs/demo.md, *Paced mode*)."""

    def __post_init__(self) -> None:
        if not 0 <= self.seed <= MAX_SEED:
            raise DemoError(f'--seed must be in 0..{MAX_SEED}, got {self.seed}')
        if not 0 <= self.eval_first <= TRAIN_SEED - self.eval_episodes:
            raise DemoError(f'--eval-seed must be in 0..{TRAIN_SEED - self.eval_episodes} '
                            f'(evaluation layouts stay below the training layouts from '
                            f'{TRAIN_SEED}), got {self.eval_first}')
        if self.obs not in OBS_KINDS:
            raise DemoError(f'--obs must be one of {", ".join(OBS_KINDS)}, got {self.obs!r}')
        for name in ('base_demos', 'base_steps', 'eval_episodes', 'budget', 'finetune_steps',
                     'sync_every', 'phones', 'pi_max_steps'):
            if getattr(self, name) < 1:
                raise DemoError(f'{name} must be at least 1, got {getattr(self, name)}')
        if not 0.0 <= self.pace_rate <= 1000.0:
            raise DemoError(f'--pace-rate must be in 0..1000 training steps per second of '
                            f'collection (0: real time), got {self.pace_rate}')
        if self.streamed_demos < 0 or self.streamed_demos > self.phones:
            raise DemoError(f'streamed_demos must be in 0..phones ({self.phones}), got '
                            f'{self.streamed_demos}')

    @classmethod
    def default(cls, **changes: Any) -> DemoPlan:
        """The full run (≤ 15 minutes on the 2-core CPU; docs/demo.md)."""
        return replace(cls(), **changes)

    @classmethod
    def quick(cls, **changes: Any) -> DemoPlan:
        """The smoke run (≤ 3 minutes): every phase, tiny sizes, scores near 0."""
        return replace(cls(base_demos=30, streamed_demos=2, base_steps=300, eval_episodes=10,
                           budget=200, finetune_steps=100, sync_every=20, phones=3,
                           pi_max_steps=200, pi_timeout_s=120.0, trainer_timeout_s=180.0),
                       **changes)

    # -- seeds --------------------------------------------------------------------------------

    def _seeds(self, offset: int, count: int) -> list[int]:
        start = TRAIN_SEED + self.seed * SEED_BLOCK + offset
        return list(range(start, start + count))

    def base_seeds(self) -> list[int]:
        """Layouts of the synthesised base demos."""
        return self._seeds(0, self.base_demos)

    def streamed_seeds(self) -> list[int]:
        """Layouts of the demos recorded through the system."""
        return self._seeds(20_000, self.streamed_demos)

    def pi_seed(self, index: int) -> int:
        """Layout of the ``index``-th instant-PI episode."""
        return self._seeds(40_000 + index, 1)[0]

    def control_seed(self, index: int) -> int:
        """Layout of the ``index``-th extra demo of the demos control."""
        return self._seeds(60_000 + index, 1)[0]

    def round_timeout_s(self) -> float:
        """How long the PI round may take: ``pi_timeout_s``, longer in paced mode."""
        return max(self.pi_timeout_s, PACED_TIMEOUT_S) if self.pace_rate else self.pi_timeout_s

    def eval_seeds(self) -> list[int]:
        """Held-out evaluation layouts (disjoint from every seed above)."""
        return list(range(self.eval_first, self.eval_first + self.eval_episodes))

    # -- recipes ------------------------------------------------------------------------------

    def spec(self) -> ObservationSpec:
        """What the policy observes."""
        if self.obs == 'perceived_state':
            return PERCEIVED_STATE_SPEC
        if self.obs == 'object_map':
            return OBJECT_MAP_SPEC
        if self.obs == 'object_map_relations':
            return MAP_RELATIONS_SPEC
        return IMAGE_SPEC if self.obs == 'image' else SIM_STATE_SPEC

    def sim_extras(self) -> tuple[str, ...]:
        """The simulated extras streams the demos and phones record: the policy's one
        (``sim_state`` for an image policy, as before; it does not observe it)."""
        if self.obs in ('perceived_state', 'object_map'):
            return (self.obs,)
        if self.obs == 'object_map_relations':
            return MAP_RELATIONS_SPEC.extras
        return (SIM_STATE_EXTRA,)

    def policy_config(self) -> PolicyConfig:
        """The prototype's policy: small U-Net, clean-sample prediction."""
        dims = {SIM_STATE_EXTRA: SIM_STATE_DIM, PERCEIVED_STATE_EXTRA: PERCEIVED_STATE_DIM,
                OBJECT_MAP_EXTRA: OBJECT_MAP_DIM, MAP_RELATIONS_EXTRA: MAP_RELATIONS_DIM}
        spec = self.spec()
        return PolicyConfig(observation=spec, extras_dims={e: dims[e] for e in spec.extras},
                            down_dims=(32, 64, 128), prediction_type='sample')

    def train_config(self) -> TrainConfig:
        """Base IL: LR 1e-3 cosine, batch 64, EMA."""
        return TrainConfig(steps=self.base_steps, batch_size=64, lr=1e-3, encoder_lr=1e-4,
                           schedule='cosine', warmup_steps=min(500, self.base_steps // 10),
                           ema=True, checkpoint_every=0, seed=self.seed)

    def online_config(self) -> OnlineConfig:
        """Finetuning of every arm: constant LR 3e-4, half demos / half new data."""
        return OnlineConfig(batch_size=self.finetune_batch, online_fraction=0.5,
                            lr=self.finetune_lr, encoder_lr=self.finetune_lr / 10,
                            sync_every=self.sync_every, seed=self.seed, device='cpu')

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for the report)."""
        return asdict(self)
