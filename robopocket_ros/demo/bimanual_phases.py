"""The phases of ``robopocket demo --task bimanual`` that differ from the single-arm demo's:
rig demos synthesised, the bimanual evaluation and the simulated rigs' round through the
running system (docs/demo.md, *Bimanual demo*). Training, finetuning and the controls are
the single-arm demo's (:mod:`robopocket_ros.demo.phases`)."""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from pathlib import Path

from robopocket_ros.dataset import DataRoot
from robopocket_ros.demo import phases
from robopocket_ros.demo.bimanual_plan import BimanualDemoPlan
from robopocket_ros.demo.phases import PhoneRound, Synthesised
from robopocket_ros.demo.system import SystemSettings
from robopocket_ros.policy import Checkpoint, DiffusionPolicy
from robopocket_ros.sim.bimanual import BimanualConfig, BimanualWorld
from robopocket_ros.sim.bimanual_executor import (
    BIMANUAL_MAX_STEPS,
    evaluate_bimanual,
)
from robopocket_ros.sim.bimanual_expert import BimanualSegment, bimanual_rollout
from robopocket_ros.sim.bimanual_recording import record_bimanual
from robopocket_ros.sim.bimanual_scoring import BimanualScore
from robopocket_ros.sim.executor import EvalResult

LOG = logging.getLogger(__name__)
TASK = 'bimanual_bagging'
SYNTH_RIG = 'sim_synth_rig'
SYNTH_DEVICES = ('sim_synth_left', 'sim_synth_right')


def expert_segment(seed: int) -> BimanualSegment:
    """The bimanual expert's demo of ``seed``'s layout."""
    return bimanual_rollout(BimanualWorld.from_seed(seed, BimanualConfig()),
                            max_steps=BIMANUAL_MAX_STEPS)


def synthesise_rig_demos(root: Path, seeds: Sequence[int], prefix: str) -> Synthesised:
    """Rig demos of ``seeds`` written into ``root`` as rig takes of the dataset writer's bag
    format (state only); the root must not be held by a dataset writer."""
    segments = [expert_segment(s) for s in seeds]
    data = DataRoot(root)
    data.acquire()
    try:
        records = record_bimanual(data, segments, rig=SYNTH_RIG, devices=SYNTH_DEVICES,
                                  user='sim_expert', task=TASK, start_ns=time.time_ns(),
                                  prefix=prefix)
    finally:
        data.release()
    return Synthesised(tuple(records), sum(s.steps for s in segments))


def control_seeds(plan: BimanualDemoPlan, steps: int) -> list[int]:
    """The fewest control-demo seeds whose rig demos add up to at least ``steps``."""
    return phases.demos_for_steps(plan, steps, lambda seed: expert_segment(seed).steps)


def evaluate_rig_checkpoint(checkpoint: Checkpoint, plan: BimanualDemoPlan
                            ) -> EvalResult[BimanualScore]:
    """Score ``checkpoint`` on the plan's held-out layouts (batched, seeded queries)."""
    policy = DiffusionPolicy.from_checkpoint(checkpoint, 'auto')
    return evaluate_bimanual(phases.seeded_predictor(policy, plan), policy.config.observation,
                             plan.eval_seeds(), BimanualConfig(),
                             exec_horizon=policy.config.exec_horizon)


async def rig_round(settings: SystemSettings, plan: BimanualDemoPlan,
                    check: Callable[[], None], startup_timeout_s: float = 180.0
                    ) -> PhoneRound:
    """Connect the rigs' phones, record the streamed rig demos, then run instant PI on every
    rig until the saved corrections reach the plan's budget of expert steps."""
    from robopocket_ros.sim.phone import PIResult
    from robopocket_ros.sim.rig_phone import RigDemoResult, RigPIResult, SimRig, SimRigConfig

    out = PhoneRound()
    rigs = [SimRig(settings.url, settings.token, SimRigConfig(
        rig=f'sim_rig_{i + 1}', devices=(f'sim_rig_{i + 1}_left', f'sim_rig_{i + 1}_right'),
        user=f'sim_user_{i + 1}', scene=f'table_{i + 1}', max_steps=plan.pi_max_steps,
        timeout_s=30.0)) for i in range(plan.rigs)]
    phones = [phone for rig in rigs for phone in rig.phones]
    t0 = time.monotonic()
    deadline = t0 + startup_timeout_s
    async with contextlib.AsyncExitStack() as stack:
        for rig in rigs:            # the left phone first: the bridge pairs them at hello
            for phone in rig.phones:
                await phases._connect(phone, deadline, check)
                stack.push_async_callback(phone.close)
        await phases._run_all([_hear_rig(rig, deadline, check) for rig in rigs], check)
        out.connect_s = time.monotonic() - t0
        LOG.info('%d rigs (%d phones) connected; the dataset writer hears them (%.1f s)',
                 len(rigs), len(phones), out.connect_s)

        t1 = time.monotonic()
        demo_rigs = rigs[:plan.streamed_demos]
        demos = await phases.stream_demos(
            [r.record_demo(s) for r, s in zip(demo_rigs, plan.streamed_seeds(), strict=True)],
            [r.hold for r in rigs[plan.streamed_demos:]], check)
        for rig, demo in zip(demo_rigs, demos, strict=True):
            assert isinstance(demo, RigDemoResult)
            out.streamed.append({'device': rig.config.rig, 'devices': list(rig.config.devices),
                                 'seed': demo.seed, 'episode': demo.episode,
                                 'steps': demo.steps, 'status': demo.acks[0].status,
                                 'partner_status': demo.acks[1].status,
                                 'frames': demo.acks[0].frames, 'points': demo.score.points})
        out.streamed_s = time.monotonic() - t1
        LOG.info('%d rig demos streamed through the bridge (%.1f s)', len(demos),
                 out.streamed_s)

        await phases._run_all([phases._wait_for_model(
            rig.phones, time.monotonic() + startup_timeout_s, check, rig.hold)
            for rig in rigs], check)
        results: dict[tuple[str, int], RigPIResult] = {}

        def runner(rig: SimRig) -> Callable[[int], Awaitable[PIResult]]:
            async def run(seed: int) -> PIResult:
                results[(rig.config.rig, seed)] = result = await rig.run_pi_episode(seed)
                return result
            return run

        await phases.pi_round(out, plan, [(r.config.rig, runner(r)) for r in rigs], check)
        for episode in out.episodes:
            result = results[(str(episode['device']), int(episode['seed']))]  # type: ignore[call-overload]
            episode['paired_queries'] = len(result.paired_queries)
            episode['partner_acks'] = result.partner_acks
    return out


async def _hear_rig(rig: object, deadline: float, check: Callable[[], None]) -> None:
    """Probe from each phone of ``rig`` in turn (both arms streaming) until the writer
    records a take each starts: it then hears both arms."""
    from robopocket_ros.sim.rig_phone import SimRig

    assert isinstance(rig, SimRig)
    for phone in rig.phones:
        await phases._wait_for_writer(phone, deadline, check, rig.hold)
