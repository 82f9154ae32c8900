"""The units of one (obs, seed) of a study; each returns the record its JSON keeps.

In order: ``base`` (synthesised demos, the base policy), ``instant_pi`` (the demo's PI arm
through the real nodes, on a copy of the base data root), ``offline_corrections`` (the same
operator rule against the frozen base, in-process), then one ``arm_<name>`` unit per arm
(finetune where the arm needs it, then score on the seed's layouts), two at a time in
processes of one torch thread each.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from robopocket_ros.dataset import DataRoot, EpisodeRecord
from robopocket_ros.dataset.catalogue.lock import INDEX_LOCK_NAME, LOCK_NAME
from robopocket_ros.dataset.catalogue.root import ROOT_ID_NAME
from robopocket_ros.demo import phases
from robopocket_ros.demo.report import latency
from robopocket_ros.demo.run import Timer, run_pi_arm
from robopocket_ros.domain.observation import Observation
from robopocket_ros.policy import Checkpoint, DiffusionPolicy
from robopocket_ros.sim import Renderer, SimConfig
from robopocket_ros.sim.corrections import Segment, collect_corrections
from robopocket_ros.sim.intervention import InterventionRule
from robopocket_ros.sim.recording import record_segments
from robopocket_ros.study.plan import ArmPlan

FORESIGHT_SAMPLES = 2
"""Plans per query, as the inference node samples them (its ``samples`` default): the
offline operator sees their medoid, as the phones do."""
MODEL = 'model.ckpt'


def arm_names(multipliers: Sequence[int]) -> list[str]:
    """Every arm of a (obs, seed), base first."""
    return ['base', 'instant_pi', *(f'demos_x{k}' for k in multipliers), 'finetune_only',
            'offline_pi']


def node_params(device: str) -> dict[str, dict[str, str]]:
    """The nodes' device parameters."""
    return {'inference': {'device': device}, 'trainer': {'online.device': device}}


def effort(pi: Mapping[str, Any], plan: ArmPlan) -> int:
    """E: the expert steps the demos arms scale (k·E) and offline PI collects."""
    return max(plan.budget, int(pi['expert_steps']))


# -- serial units ----------------------------------------------------------------------------

def base_unit(plan: ArmPlan, work: Path, progress: bool) -> dict[str, Any]:
    """Synthesise the base demos into ``work/data`` and train ``work/base.ckpt``."""
    synth = phases.synthesise_demos(work / 'data', plan.base_seeds(), plan, 'base')
    trained = phases.train_base(plan, work / 'data', work / 'base.ckpt', progress)
    if trained.interrupted:          # train() saved what it had; the unit is not finished
        raise KeyboardInterrupt
    return {'version': trained.version, 'steps': trained.steps,
            'final_loss': trained.final_loss, 'demos': len(synth.records),
            'demo_expert_steps': synth.expert_steps}


def instant_pi_unit(plan: ArmPlan, work: Path, base: Path, base_steps: int,
                    env: Mapping[str, str] | None) -> dict[str, Any]:
    """The demo's instant-PI arm through the real nodes on a copy of ``base/data``."""
    import torch

    data_root = work / 'data'
    shutil.copytree(base / 'data', data_root, ignore=shutil.ignore_patterns(
        LOCK_NAME, INDEX_LOCK_NAME, ROOT_ID_NAME))
    timer = Timer()
    pi = run_pi_arm(plan, data_root, base / 'base.ckpt', base_steps, work / 'logs', env, timer,
                    node_params(plan.device))
    torch.set_num_threads(plan.base_threads)
    pi.model.save(work / MODEL)
    round_ = pi.round
    trained_on = set(pi.state.get('episodes', []))
    bags = DataRoot(data_root).episodes(kind='correction')
    return {
        'version': pi.model.version, 'expert_steps': round_.expert_steps,
        'operator_steps': sum(int(e['policy_steps']) + int(e['expert_steps'])  # type: ignore[call-overload]
                              for e in round_.episodes),
        'episodes': round_.saved_corrections, 'corrections_unsaved': round_.unsaved_corrections,
        'correction_bags': len(bags),
        'corrections_trained': sum(b.meta.episode_id in trained_on for b in bags),
        'pi_episodes': len(round_.episodes), 'budget_reached': round_.budget_reached,
        'finetune_steps': int(pi.state['step']) - base_steps,
        'streamed_demos': len(round_.streamed), 'model_versions': round_.versions,
        'latency_ms': latency(round_.latencies_ms, []), 'exit_codes': pi.exit_codes,
        'per_episode': round_.episodes, 'timings_s': timer.all(), 'paced': round_.pace,
    }


def _sampler(policy: DiffusionPolicy, seed: int) -> Any:
    queries = 0

    def predict(observations: list[Observation]) -> npt.NDArray[np.float32]:
        nonlocal queries
        queries += 1
        first = (seed * 10**6 + queries) * 64 * FORESIGHT_SAMPLES
        return policy.sample(observations, [
            [first + j * FORESIGHT_SAMPLES + k for k in range(FORESIGHT_SAMPLES)]
            for j in range(len(observations))])

    return predict


def offline_corrections_unit(plan: ArmPlan, work: Path, base: Path, target: int
                             ) -> dict[str, Any]:
    """HG-DAgger corrections of the FROZEN base, in-process, on the PI arm's layouts
    (``plan.phones`` episodes at a time, as the phones run them) until their expert steps
    reach ``target``; written as correction bags into ``work/data``."""
    import torch

    torch.set_num_threads(plan.base_threads)
    policy = DiffusionPolicy.from_checkpoint(Checkpoint.load(base / 'base.ckpt'), 'auto')
    predict = _sampler(policy, plan.seed)
    config = SimConfig()
    segments: list[Segment] = []
    episodes: list[dict[str, Any]] = []
    while sum(s.steps for s in segments) < target:
        seeds = [plan.pi_seed(len(episodes) + i) for i in range(plan.phones)]
        run = collect_corrections(predict, policy.config.observation, seeds, config,
                                  InterventionRule(), exec_horizon=policy.config.exec_horizon,
                                  max_steps=plan.pi_max_steps, sampled=True)
        segments += run.segments
        for seed, score in zip(seeds, run.scores, strict=True):
            mine = [s.steps for s in run.segments if s.seed == seed]
            episodes.append({'seed': seed, 'points': score.points, 'corrections': len(mine),
                             'expert_steps': sum(mine), 'policy_steps': score.steps - sum(mine)})
    renderer = Renderer(geometry=config.geometry) if plan.obs == 'image' else None
    root = DataRoot(work / 'data')
    root.acquire()
    try:
        record_segments(root, segments, device='sim_offline', user='sim_expert',
                        task=phases.TASK, robot_base=config.robot_base_pose(),
                        start_ns=time.time_ns(), prefix='offline', renderer=renderer,
                        extras=plan.sim_extras())
    finally:
        root.release()
    return {'target': target, 'expert_steps': sum(s.steps for s in segments),
            'operator_steps': sum(e['expert_steps'] + e['policy_steps'] for e in episodes),
            'episodes': len(segments), 'pi_episodes': len(episodes), 'per_episode': episodes}


# -- arm units (in worker processes) ---------------------------------------------------------

def _records(root: Path, kind: str) -> list[EpisodeRecord]:
    return DataRoot(root).episodes(kind=kind, status='complete')


def arm_unit(arm: str, plan: ArmPlan, cell: Path, work: Path, records: Mapping[str, Any]
             ) -> dict[str, Any]:
    """Finetune the arm ``arm`` where it needs it, save ``work/model.ckpt``, score it on the
    seed's layouts. ``records``: the finished serial units' records by name."""
    import torch

    torch.set_num_threads(1)
    pi, offline = records['instant_pi'], records['offline_corrections']
    out: dict[str, Any]
    if arm == 'base':
        model_path = cell / 'base' / 'base.ckpt'
        model = Checkpoint.load(model_path)
        out = {'expert_steps': 0, 'operator_steps': 0, 'episodes': 0, 'finetune_steps': 0}
    elif arm == 'instant_pi':
        model_path = cell / arm / MODEL
        model = Checkpoint.load(model_path)
        out = {key: pi[key] for key in ('expert_steps', 'operator_steps', 'episodes',
                                        'finetune_steps')}
    else:
        additions: list[EpisodeRecord] = []
        if arm.startswith('demos_x'):
            control = phases.synthesise_demos(
                work / 'control_demos',
                phases.demos_for_steps(plan, int(arm.removeprefix('demos_x')) * effort(pi, plan)),
                plan, 'control')
            additions = list(control.records)
            out = {'expert_steps': control.expert_steps, 'operator_steps': control.expert_steps,
                   'episodes': len(additions)}
        elif arm == 'offline_pi':
            additions = _records(cell / 'offline_corrections' / 'data', 'correction')
            out = {key: offline[key] for key in ('expert_steps', 'operator_steps', 'episodes')}
        else:
            out = {'expert_steps': 0, 'operator_steps': 0, 'episodes': 0}
        demos = _records(cell / 'instant_pi' / 'data', 'demo')   # the PI trainer's demo pool
        model, losses = phases.finetune_arm(Checkpoint.load(cell / 'base' / 'base.ckpt'),
                                            demos, additions, replace(plan, base_threads=1),
                                            arm.replace('_', '-'))
        model_path = work / MODEL
        model.save(model_path)
        out['finetune_steps'] = plan.finetune_steps
        out['final_loss'] = float(np.mean(losses[-50:])) if losses else None
    result = phases.evaluate_checkpoint(model, plan)
    return {**out, 'version': model.version, 'checkpoint': str(model_path.relative_to(cell)),
            'score': round(result.mean_score, 4), 'layouts': [result.seeds[0], result.seeds[-1]],
            'points': [s.points for s in result.scores]}
