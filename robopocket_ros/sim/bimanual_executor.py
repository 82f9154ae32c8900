"""Closed-loop evaluation of a bimanual policy on the two-arm bagging task.

Like :func:`~robopocket_ros.sim.executor.evaluate`: each replanning step makes ONE
``predict`` call for all running episodes, then both arms execute the first
``exec_horizon`` steps of their halves of the 20-value actions. The rig observation comes
from :func:`~robopocket_ros.domain.observation.build_observation` with both arms' frames (TCP pose,
measured width, the ``bimanual_state`` extra; no images) and both robot bases, as training
and the inference node build it.
"""

from __future__ import annotations

from collections.abc import Sequence

from robopocket_ros.domain.actions import ACTION_DIM, decode_arm_actions
from robopocket_ros.domain.observation import (
    Observation,
    ObservationSpec,
    TimedFrame,
    build_observation,
)
from robopocket_ros.geometry import GeometryError
from robopocket_ros.sim.bimanual import (
    ARM_NAMES,
    BIMANUAL_STATE_EXTRA,
    BimanualConfig,
    BimanualState,
    BimanualWorld,
    encode_bimanual_state,
)
from robopocket_ros.sim.bimanual_scoring import BimanualScore, score_bimanual
from robopocket_ros.sim.errors import SimError
from robopocket_ros.sim.executor import EXEC_HORIZON, EvalResult, PredictFn, check_actions
from robopocket_ros.sim.world import CONTROL_DT

BIMANUAL_MAX_STEPS = 120
"""Control steps per bimanual evaluation episode (12 s; the expert needs about 30)."""


def arm_frame(state: BimanualState, arm: int, stamp_ns: int | None = None, seq: int = -1
              ) -> TimedFrame:
    """Arm ``arm``'s frame of ``state`` (stamp: the state's step time unless given)."""
    stamp = round(state.step * CONTROL_DT * 1e9) if stamp_ns is None else stamp_ns
    return TimedFrame(stamp_ns=stamp, tcp_pose=state.tcps[arm], gripper_width=state.widths[arm],
                      seq=seq, extras={BIMANUAL_STATE_EXTRA: encode_bimanual_state(state, arm)})


def observe_rig(state: BimanualState, spec: ObservationSpec, config: BimanualConfig
                ) -> Observation:
    """The bimanual policy's observation of ``state``: both arms' frames and robot bases."""
    if spec.arms != ARM_NAMES or spec.image_size is not None:
        raise SimError(f'the bimanual sim observes state only, arms {list(ARM_NAMES)}; got '
                       f'arms {list(spec.arms)}, image_size {spec.image_size}')
    frames = {name: arm_frame(state, i) for i, name in enumerate(ARM_NAMES)}
    bases = {name: config.robot_base_pose(i) for i, name in enumerate(ARM_NAMES)}
    return build_observation(spec, frames, bases)


def evaluate_bimanual(predict: PredictFn, spec: ObservationSpec, seeds: Sequence[int],
                      config: BimanualConfig | None = None, *,
                      exec_horizon: int = EXEC_HORIZON,
                      max_steps: int = BIMANUAL_MAX_STEPS) -> EvalResult[BimanualScore]:
    """Run ``predict`` ((B, H, 20) actions) closed-loop on the layouts of ``seeds``; score
    each episode with :func:`~robopocket_ros.sim.bimanual_scoring.score_bimanual`.

    An episode ends when the bar rests in the bag, released, or after ``max_steps`` steps.
    """
    if exec_horizon < 1 or max_steps < 1:
        raise SimError('exec_horizon and max_steps must be at least 1')
    cfg = config or BimanualConfig()
    worlds = [BimanualWorld.from_seed(int(s), cfg) for s in seeds]
    running = list(range(len(worlds)))
    queries = 0
    while running:
        observations = [observe_rig(worlds[i].state, spec, cfg) for i in running]
        actions = check_actions(predict(observations), len(running), exec_horizon,
                                2 * ACTION_DIM)
        queries += 1
        for j, i in enumerate(running):
            world = worlds[i]
            try:
                (lp, lw), (rp, rw) = decode_arm_actions(list(world.state.tcps),
                                                        actions[j, :exec_horizon])
            except GeometryError as exc:
                raise SimError(f'episode {i} (seed {seeds[i]}): undecodable actions: {exc}'
                               ) from exc
            for k in range(exec_horizon):
                if world.state.solved or world.state.step >= max_steps:
                    break
                world.step(lp[k], float(lw[k]), rp[k], float(rw[k]))
        running = [i for i in running
                   if not worlds[i].state.solved and worlds[i].state.step < max_steps]
    scores = tuple(score_bimanual(w.record, w.state) for w in worlds)
    return EvalResult(seeds=tuple(int(s) for s in seeds), scores=scores,
                              queries=queries)

