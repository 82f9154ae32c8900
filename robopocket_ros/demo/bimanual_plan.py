"""What one ``robopocket demo --task bimanual`` run does: the single-arm demo's recipe
(:class:`~robopocket_ros.demo.plan.DemoPlan`) for the two-arm bagging task.

The policy observes both arms' TCP poses, widths and ``bimanual_state`` extras and acts for
both (20 values per step). The sizes are the single-arm demo's scaled to the shorter task
(the bimanual expert bags the bar in about 30 control steps, the single-arm expert sorts
the blocks in about 110): fewer demo, base and finetuning steps, a smaller budget of expert
steps, shorter episodes, and rigs (two phones each) in place of phones.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from robopocket_ros.demo.errors import DemoError
from robopocket_ros.demo.plan import DemoPlan
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.policy import PolicyConfig
from robopocket_ros.sim.bimanual import ARM_NAMES, BIMANUAL_STATE_DIM, BIMANUAL_STATE_EXTRA

BIMANUAL_STATE_SPEC = ObservationSpec(image_size=None, tcp_pose=True, gripper=True,
                                      extras=(BIMANUAL_STATE_EXTRA,), arms=ARM_NAMES)
"""Both TCP poses, both widths, both arms' ``bimanual_state`` (SIMULATION ONLY)."""


@dataclass(frozen=True)
class BimanualDemoPlan(DemoPlan):
    """Sizes of one bimanual run; ``phones`` counts the rigs' phones (two per rig) and
    ``streamed_demos`` rig demos, at most one per rig."""

    task: str = 'bimanual'
    base_demos: int = 100
    streamed_demos: int = 2
    base_steps: int = 2000
    budget: int = 600
    finetune_steps: int = 600
    sync_every: int = 50
    phones: int = 4
    pi_max_steps: int = 200
    """Control steps (10 Hz, real time, waiting for the first foresight included) before a
    PI episode is cut off; evaluation episodes get 120 (the expert needs about 30)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.obs not in ('state', 'sim_state'):
            raise DemoError(f"the bimanual demo observes the simulated state only (--obs "
                            f"state), got {self.obs!r}")
        if self.phones % 2:
            raise DemoError(f'phones must be even (two per rig), got {self.phones}')
        if self.streamed_demos > self.rigs:
            raise DemoError(f'streamed_demos must be in 0..rigs ({self.rigs}), got '
                            f'{self.streamed_demos}')

    @property
    def rigs(self) -> int:
        """Simulated rigs (two phones each)."""
        return self.phones // 2

    @classmethod
    def default(cls, **changes: Any) -> BimanualDemoPlan:
        """The full run (docs/demo.md, *Bimanual demo*)."""
        return replace(cls(), **changes)

    @classmethod
    def quick(cls, **changes: Any) -> BimanualDemoPlan:
        """The smoke run (≤ 2.5 minutes): every phase, tiny sizes."""
        return replace(cls(base_demos=24, streamed_demos=1, base_steps=300, eval_episodes=10,
                           budget=90, finetune_steps=60, sync_every=10, phones=4,
                           pi_max_steps=150, pi_timeout_s=120.0, trainer_timeout_s=180.0),
                       **changes)

    def spec(self) -> ObservationSpec:
        """What the policy observes: both arms' state."""
        return BIMANUAL_STATE_SPEC

    def policy_config(self) -> PolicyConfig:
        """The prototype's policy for both arms: small U-Net, clean-sample prediction."""
        return PolicyConfig(observation=self.spec(),
                            extras_dims={BIMANUAL_STATE_EXTRA: BIMANUAL_STATE_DIM},
                            action_dim=20, down_dims=(32, 64, 128), prediction_type='sample')
