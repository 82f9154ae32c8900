"""Expert data in-process: whole demonstrations and HG-DAgger corrections of a policy.

The simulated phone records the same things through the real bridge; these functions run
the same operator logic without ROS, for tests, benchmarks and quick experiments. A
:class:`Segment` holds the scene states of expert-controlled steps only: ``states[0]`` is
the state where the expert took control, ``states[k]`` the state after its k-th step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from robopocket_ros.domain.actions import decode_actions
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.domain.trajectory import Trajectory
from robopocket_ros.foresight.uncertainty import plan_spread
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.executor import (
    EXEC_HORIZON,
    MAX_STEPS,
    PredictFn,
    check_actions,
    observe,
    spec_sensors,
)
from robopocket_ros.sim.expert import ExpertConfig, plan
from robopocket_ros.sim.intervention import (
    Decision,
    InterventionOperator,
    InterventionRule,
    compare_plans,
)
from robopocket_ros.sim.render import Renderer
from robopocket_ros.sim.scoring import EpisodeScore, score_episode
from robopocket_ros.sim.world import CONTROL_DT, SceneState, SimConfig, World


@dataclass(frozen=True, eq=False)
class Segment:
    """Consecutive expert-controlled states of one episode."""

    seed: int
    kind: Literal['demo', 'correction']
    states: tuple[SceneState, ...]
    context: tuple[SceneState, ...] = ()
    """The episode's states before the segment: what a phone streaming the whole episode
    had seen when the take began (its ``object_map`` memory is rebuilt from them)."""

    @property
    def steps(self) -> int:
        """Expert-controlled control steps (the expert effort it cost)."""
        return len(self.states) - 1


def expert_rollout(world: World, expert: ExpertConfig | None = None,
                   replan_every: int = EXEC_HORIZON, max_steps: int = MAX_STEPS) -> Segment:
    """The expert finishes ``world``'s task from its current state, replanning every
    ``replan_every`` steps, until solved or ``max_steps`` (counted from the episode start)."""
    states = [world.state]
    while not world.state.solved and world.state.step < max_steps:
        p = plan(world.state, world.config.geometry, expert)
        poses, widths = p.window(world.state.tcp, world.state.width, replan_every)
        for pose, width in zip(poses, widths, strict=True):
            states.append(world.step(pose, float(width)))
            if world.state.solved or world.state.step >= max_steps:
                break
    return Segment(seed=world.layout.seed, kind='demo', states=tuple(states))


def expert_demo(seed: int, config: SimConfig | None = None,
                expert: ExpertConfig | None = None, replan_every: int = EXEC_HORIZON,
                max_steps: int = MAX_STEPS) -> Segment:
    """A whole demonstration: the expert solves the layout of ``seed``, replanning often."""
    return expert_rollout(World.from_seed(seed, config), expert, replan_every, max_steps)


@dataclass(frozen=True)
class CorrectionRun:
    """Corrections recorded while a policy ran with the operator watching."""

    segments: tuple[Segment, ...]
    scores: tuple[EpisodeScore, ...]
    """Scores of the assisted episodes (policy + corrections), one per seed."""
    queries: int

    @property
    def expert_steps(self) -> int:
        """Total expert-controlled steps over all segments."""
        return sum(s.steps for s in self.segments)


def collect_corrections(predict: PredictFn, spec: ObservationSpec, seeds: Sequence[int],
                        config: SimConfig | None = None, rule: InterventionRule | None = None,
                        *, expert: ExpertConfig | None = None, exec_horizon: int = EXEC_HORIZON,
                        max_steps: int = MAX_STEPS, renderer: Renderer | None = None,
                        sampled: bool = False) -> CorrectionRun:
    """Run ``predict`` on each layout with an HG-DAgger operator; return its corrections.

    ``sampled``: ``predict`` returns K plans per observation, (B, K, H, 10), as the
    inference node draws them; the policy's plan is then their medoid, and its spread is
    what the rule's ``spread`` trigger looks at.

    Every replanning step makes one batched ``predict`` call. Each episode's plan is
    compared with the expert's from the same state; the operator takes over when they
    disagree, the expert then executes its own plan step by step, and control goes back to
    the policy when the operator hands back (the policy is still queried meanwhile, so the
    operator can see whether it agrees again).
    """
    cfg = config or SimConfig()
    r = rule or InterventionRule()
    if spec.image_size is not None and renderer is None:
        renderer = Renderer(geometry=cfg.geometry)
    reference = cfg.robot_base_pose()
    worlds = [World.from_seed(int(s), cfg) for s in seeds]
    sensors = [spec_sensors(spec, int(s)) for s in seeds]
    histories: list[list[SceneState]] = [[w.state] for w in worlds]
    operators = [InterventionOperator(r) for _ in worlds]
    open_segments: dict[int, list[SceneState]] = {}
    segments: list[Segment] = []

    def close(i: int) -> None:
        states = open_segments.pop(i, None)
        if states is not None and len(states) > 1:
            before = histories[i][:len(histories[i]) - len(states)]
            segments.append(Segment(seed=int(seeds[i]), kind='correction',
                                    states=tuple(states), context=tuple(before)))

    def step(i: int, pose: FloatArray, width: float) -> SceneState:
        state = worlds[i].step(pose, width)
        sensors[i].note(state)
        histories[i].append(state)
        return state

    running = list(range(len(worlds)))
    queries = 0
    while running:
        observations = [observe(worlds[i].state, spec, reference, renderer,
                                sensors=sensors[i]) for i in running]
        plans = _plans(predict(observations), len(running), exec_horizon, sampled)
        queries += 1
        for j, i in enumerate(running):
            world, operator = worlds[i], operators[i]
            state = world.state
            policy_poses, policy_widths, spread = policy_plan(state.tcp, plans[j])
            expert_plan = plan(state, cfg.geometry, expert)
            expert_poses, expert_widths = expert_plan.window(state.tcp, state.width,
                                                             policy_poses.shape[0])
            decision = operator.on_plan(compare_plans(
                policy_poses[:, :3, 3], policy_widths, expert_poses[:, :3, 3], expert_widths,
                r, spread))
            if decision is Decision.TAKE_OVER:
                open_segments[i] = [state]
            for k in range(exec_horizon):
                if world.state.solved or world.state.step >= max_steps:
                    break
                if operator.correcting:
                    open_segments[i].append(step(i, expert_poses[k], float(expert_widths[k])))
                    if operator.on_expert_step() is Decision.HAND_BACK:
                        close(i)
                        break
                else:
                    step(i, policy_poses[k], float(policy_widths[k]))
        still = []
        for i in running:
            if worlds[i].state.solved or worlds[i].state.step >= max_steps:
                close(i)
            else:
                still.append(i)
        running = still
    scores = tuple(score_episode(w.record, w.state) for w in worlds)
    return CorrectionRun(segments=tuple(segments), scores=scores, queries=queries)



def _plans(raw: npt.ArrayLike, batch: int, exec_horizon: int, sampled: bool
           ) -> npt.NDArray[np.float64]:
    """``predict``'s output as checked (B, K, H, 10) plans (K = 1 unless ``sampled``)."""
    if not sampled:
        return check_actions(raw, batch, exec_horizon)[:, None]
    a = np.asarray(raw, dtype=np.float64)
    if a.ndim != 4:
        raise SimError(f'a sampled predict must return (B, K, H, 10) plans, got {a.shape}')
    flat = check_actions(a.reshape(-1, *a.shape[2:]), a.shape[0] * a.shape[1], exec_horizon)
    if a.shape[0] != batch:
        raise SimError(f'predict returned plans for {a.shape[0]} observations, not {batch}')
    return flat.reshape(a.shape)


def policy_plan(tcp: FloatArray, plans: npt.NDArray[np.float64]
                ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """The poses and widths of the plan a phone would show for K raw plans (K, H, 10) from
    ``tcp``, and their per-waypoint spread (None for K = 1): the medoid, as the inference
    node picks it."""
    decoded = [decode_actions(tcp, p) for p in plans]
    if len(decoded) == 1:
        return decoded[0][0], decoded[0][1], None
    spread = plan_spread([Trajectory(poses, widths, CONTROL_DT) for poses, widths in decoded])
    poses, widths = decoded[spread.chosen]
    return poses, widths, spread.spread
