"""The scripted bimanual expert: plans both arms for the rest of the bagging task.

From any state it opens a gripper that is closed without holding its end, brings each free
arm above its end of the bar and down to its grasp point (an arm that holds its end waits),
closes both at once, lifts both together, carries the bar over the bag (turning it along the
bag; a bar already over the bag is not lifted again, so replanning every step converges),
lowers it in, opens both at once and lifts both away. Moves of both arms that carry
the bar take the same number of steps, so the grasp points stay level. The plans are 10 Hz
windows like the single-arm expert's (:class:`~robopocket_ros.sim.expert.ExpertPlan`), one
per arm and of equal length.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from robopocket_ros.sim.bimanual import BarGeometry, BimanualState, BimanualWorld
from robopocket_ros.sim.executor import EXEC_HORIZON, MAX_STEPS
from robopocket_ros.sim.expert import ExpertConfig, ExpertPlan, PlanBuilder
from robopocket_ros.sim.world import FloatArray

BimanualPlan = tuple[ExpertPlan, ExpertPlan]
"""The left arm's plan and the right arm's, of equal length."""


class _PairBuilder:
    """Two arms' plans built side by side, padded to equal length after every move."""

    def __init__(self, state: BimanualState, config: ExpertConfig) -> None:
        self.arms = tuple(PlanBuilder(state.tcps[i], state.widths[i], config) for i in range(2))

    def sync(self) -> None:
        """Let the arm that is ahead wait for the other."""
        n = max(len(b.poses) for b in self.arms)
        for b in self.arms:
            b.hold(n - len(b.poses))

    def move(self, targets: FloatArray, width: float) -> None:
        """Both TCPs to ``targets`` (2, 3) in the same number of steps."""
        n = max(b.steps_to(t) for b, t in zip(self.arms, targets, strict=True))
        for b, t in zip(self.arms, targets, strict=True):
            b.move(t, width, steps=n)
        self.sync()

    def gripper(self, width: float) -> None:
        """Close or open both grippers at once."""
        for b in self.arms:
            b.gripper(width)

    def positions(self) -> FloatArray:
        """Both TCPs' planned positions (2, 3) so far."""
        return np.stack([b.pose[:3, 3] for b in self.arms])

    def plan(self) -> BimanualPlan:
        return self.arms[0].plan(), self.arms[1].plan()


def plan_bimanual(state: BimanualState, bar: BarGeometry | None = None,
                  config: ExpertConfig | None = None) -> BimanualPlan:
    """Both arms' plans for the rest of the task from ``state`` (empty when solved)."""
    geo = bar or BarGeometry()
    cfg = config or ExpertConfig()
    pair = _PairBuilder(state, cfg)
    if state.solved:
        return pair.plan()
    floor = float(state.bag[2])
    travel_z = floor + cfg.travel_height
    offsets = np.zeros((2, 3))
    if not all(state.held):
        for i, b in enumerate(pair.arms):
            if state.held[i]:
                offsets[i] = state.ends[i] - state.tcps[i, :3, 3]
                continue
            if state.closed[i]:
                b.gripper(cfg.open_width)
            b.travel_to(state.ends[i, :2], float(state.ends[i, 2]), travel_z, cfg.open_width)
        pair.sync()
        pair.gripper(cfg.closed_width)
    else:
        offsets = state.ends - state.tcps[:, :3, 3]
    here = pair.positions()
    goal = np.array([[0.0, geo.grasp_half, 0.0], [0.0, -geo.grasp_half, 0.0]])
    goal[:, :2] += state.bag[:2]
    if np.linalg.norm(here[:, :2] + offsets[:, :2] - goal[:, :2], axis=1).max() > 0.01:
        pair.move(np.column_stack([here[:, :2], travel_z - offsets[:, 2]]), cfg.closed_width)
        pair.move(np.column_stack([goal[:, :2], np.full(2, travel_z)]) - offsets,
                  cfg.closed_width)
    rest = floor + geo.bar_size / 2 + 0.01
    pair.move(np.column_stack([goal[:, :2], np.full(2, rest)]) - offsets, cfg.closed_width)
    pair.gripper(cfg.open_width)
    here = pair.positions()
    pair.move(np.column_stack([here[:, :2], np.full(2, travel_z)]), cfg.open_width)
    return pair.plan()


@dataclass(frozen=True, eq=False)
class BimanualSegment:
    """Consecutive expert-controlled states of one bimanual episode."""

    seed: int
    kind: Literal['demo', 'correction']
    states: tuple[BimanualState, ...]

    @property
    def steps(self) -> int:
        """Expert-controlled control steps."""
        return len(self.states) - 1


def bimanual_rollout(world: BimanualWorld, expert: ExpertConfig | None = None,
                     replan_every: int = EXEC_HORIZON,
                     max_steps: int = MAX_STEPS) -> BimanualSegment:
    """The expert finishes ``world``'s task from its current state, replanning every
    ``replan_every`` steps, until solved or ``max_steps`` (counted from the episode start)."""
    states = [world.state]
    while not world.state.solved and world.state.step < max_steps:
        s = world.state
        left, right = plan_bimanual(s, world.config.bar, expert)
        if len(left) == 0:
            break
        lp, lw = left.window(s.tcps[0], s.widths[0], replan_every)
        rp, rw = right.window(s.tcps[1], s.widths[1], replan_every)
        for k in range(replan_every):
            states.append(world.step(lp[k], float(lw[k]), rp[k], float(rw[k])))
            if world.state.solved or world.state.step >= max_steps:
                break
    return BimanualSegment(seed=world.layout.seed, kind='demo', states=tuple(states))
