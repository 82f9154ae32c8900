"""One whole demo run: phases in order, the system stopped on every way out, the report."""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Callable, Coroutine, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from robopocket_ros.dataset import DataRoot, EpisodeRecord
from robopocket_ros.demo import phases, report
from robopocket_ros.demo.errors import DemoError
from robopocket_ros.demo.plan import DemoPlan
from robopocket_ros.demo.system import DemoSystem, SystemSettings, node_env
from robopocket_ros.policy import Checkpoint
from robopocket_ros.sim import MAX_POINTS, EvalResult
from robopocket_ros.util.atomic import write_atomic

LOG = logging.getLogger(__name__)
T = TypeVar('T')


class Timer:
    """Wall time of each phase, in order."""

    def __init__(self) -> None:
        self.start = time.monotonic()
        self.phases: dict[str, float] = {}

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Time the block as phase ``name``."""
        LOG.info('== %s', name)
        t0 = time.monotonic()
        try:
            yield
        finally:
            self.phases[name] = self.phases.get(name, 0.0) + time.monotonic() - t0

    def all(self) -> dict[str, float]:
        """Every phase and the total."""
        return {**{k: round(v, 2) for k, v in self.phases.items()},
                'total': round(time.monotonic() - self.start, 2)}


def check_out_dir(out: Path) -> None:
    """Refuse an output directory that already holds a demo's dataset (nothing is lost)."""
    if out.exists() and not out.is_dir():
        raise DemoError(f'--out {out} exists and is not a directory')
    for sub in ('data', 'control_demos'):
        if (out / sub).exists() and any((out / sub).iterdir()):
            raise DemoError(f'{out / sub} already holds data from an earlier run: choose a new '
                            '--out (or delete that directory)')


def _score(result: EvalResult[Any]) -> dict[str, Any]:
    return {'score': round(result.mean_score, 4), 'success_rate': round(result.success_rate, 4),
            'points': [s.points for s in result.scores]}


def _timed(timer: Timer, name: str, fn: Callable[[], T]) -> T:
    with timer.phase(name):
        return fn()


@dataclass(frozen=True)
class PIArm:
    """What the instant-PI arm gave through the running nodes."""

    round: phases.PhoneRound
    state: dict[str, Any]
    """The trainer's ``online_state.json`` at its last step."""
    model: Checkpoint
    """The trainer's model at base step + F (``latest.ckpt``)."""
    exit_codes: dict[str, int]


RoundFn = Callable[[SystemSettings, Any, Callable[[], None]], Coroutine[Any, Any,
                                                                       phases.PhoneRound]]
"""The simulated operators' round through the running nodes (settings, plan, node check)."""


def run_pi_arm(plan: DemoPlan, data_root: Path, base_checkpoint: Path, base_step: int,
               log_dir: Path, env: Mapping[str, str] | None, timer: Timer,
               extra: Mapping[str, Mapping[str, str]] | None = None,
               round_fn: RoundFn = phases.phone_round) -> PIArm:
    """Start the five nodes on ``data_root`` (the trainer finetuning ``base_checkpoint`` up to
    ``base_step`` + F), run ``round_fn`` (the phones' round; the bimanual demo's rigs), wait
    for the trainer's last step and stop every node (also on any error). ``extra``: more
    node parameters (e.g. the device). Leaves torch at one thread."""
    import torch

    max_steps = base_step + plan.finetune_steps
    online = plan.online_config()
    settings = SystemSettings.create(
        data_root, base_checkpoint, log_dir, max_steps=max_steps,
        sync_every=plan.sync_every, batch_size=online.batch_size, lr=online.lr,
        encoder_lr=online.encoder_lr, online_fraction=online.online_fraction, seed=plan.seed)
    system = DemoSystem(settings, node_env(env), extra)
    torch.set_num_threads(1)
    try:
        with timer.phase('start_system'):
            system.start()
        with timer.phase('phones'):
            round_ = asyncio.run(round_fn(settings, plan, system.check))
        with timer.phase('trainer_finish'):
            state = system.wait_for_trainer(max_steps, plan.trainer_timeout_s)
            pi_model = Checkpoint.load(system.latest_checkpoint())
    finally:
        with timer.phase('stop_system'):
            codes = system.stop()
    return PIArm(round_, state, pi_model, codes)


@dataclass(frozen=True)
class DemoTask:
    """What a task brings to the demo's phases: its expert demos, its controls' demo seeds,
    its scoring, its operators' round and what its report adds (block sorting here, the
    bimanual task in :mod:`robopocket_ros.demo.bimanual`)."""

    name: str
    synthesise: Callable[[Path, Sequence[int], Any, str], phases.Synthesised]
    """(root, seeds, plan, prefix): expert demos of ``seeds`` written into ``root``."""
    control_seeds: Callable[[Any, int], list[int]]
    """(plan, steps): the fewest control-demo seeds adding up to ``steps`` expert steps."""
    evaluate: Callable[[Checkpoint, Any], EvalResult[Any]]
    """(checkpoint, plan): its score on the plan's held-out layouts."""
    max_points: int
    round_fn: RoundFn = phases.phone_round
    report_extras: Callable[[Any, Sequence[EpisodeRecord]], dict[str, dict[str, Any]]] = (
        lambda plan, corrections: {})
    """(plan, correction bags): more keys for the report's sections (``data``, ``pi``)."""


BLOCK_SORTING = DemoTask('block_sorting', phases.synthesise_demos, phases.demos_for_steps,
                         phases.evaluate_checkpoint, MAX_POINTS)
"""The single-arm block-sorting demo with simulated phones."""


def run_demo(plan: DemoPlan, out: Path, env: Mapping[str, str] | None = None,
             progress: bool = True, task: DemoTask = BLOCK_SORTING) -> dict[str, Any]:
    """Run every phase of ``task`` into ``out``; returns the report (also report.json)."""
    import torch

    check_out_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    data_root = out / 'data'
    timer = Timer()
    torch.set_num_threads(plan.base_threads)

    # 1. base demos, synthesised (the bulk) ----------------------------------------------
    synth = _timed(timer, 'synthesise_base_demos', lambda: task.synthesise(
        data_root, plan.base_seeds(), plan, 'base'))
    LOG.info('%d base demos (%d expert steps) in %s', len(synth.records), synth.expert_steps,
             data_root)

    # 2. base policy, 3. its score --------------------------------------------------------
    trained = _timed(timer, 'train_base', lambda: phases.train_base(
        plan, data_root, out / 'base.ckpt', progress))
    if trained.interrupted:          # train() saved what it had; the demo stops here
        raise KeyboardInterrupt
    base = Checkpoint.load(trained.checkpoint)
    base_eval = _timed(timer, 'eval_base', lambda: task.evaluate(base, plan))
    LOG.info('base policy %s: score %.3f on %d layouts', base.version, base_eval.mean_score,
             len(base_eval.scores))
    base_losses = list((base.training or {}).get('losses', []))

    # 4.-6. the running system: streamed demos, instant PI, the trainer's last step ---------
    pi = run_pi_arm(plan, data_root, trained.checkpoint, trained.steps, out / 'logs', env, timer,
                    round_fn=task.round_fn)
    round_, state, pi_model, codes = pi.round, pi.state, pi.model, pi.exit_codes
    bare_ms = phases.bare_model_ms(pi_model)    # one torch thread, as the inference node
    torch.set_num_threads(plan.base_threads)
    LOG.info('system stopped: %s', codes)
    pi_model.save(out / 'instant_pi.ckpt')
    pi_losses = list((pi_model.training or {}).get('losses', []))[trained.steps:]

    root = DataRoot(data_root)
    demos = root.episodes(kind='demo', status='complete')
    correction_bags = root.episodes(kind='correction')
    trained_on = set(state.get('episodes', []))
    corrections_trained = sum(r.meta.episode_id in trained_on for r in correction_bags)

    # 7. controls at the same expert effort and the same finetuning steps -------------------
    control_steps = max(plan.budget, round_.expert_steps)
    control = _timed(timer, 'synthesise_control_demos', lambda: task.synthesise(
        out / 'control_demos', task.control_seeds(plan, control_steps), plan, 'control'))
    controls = _timed(timer, 'finetune_controls', lambda: phases.finetune_controls(
        trained.checkpoint, demos, control.records, plan, out))
    demos_model, demos_losses = controls['demos']
    ft_model, ft_losses = controls['finetune_only']

    # 8. evaluation of every arm on the same layouts ----------------------------------------
    with timer.phase('eval_arms'):
        evals = {name: task.evaluate(model, plan) for name, model in
                 (('instant_pi', pi_model), ('demos', demos_model),
                  ('finetune_only', ft_model))}

    streamed_steps = sum(int(d['steps']) for d in round_.streamed)  # type: ignore[call-overload]
    extras = task.report_extras(plan, correction_bags)
    doc: dict[str, Any] = {
        'out': str(out),
        'task': task.name,
        'plan': plan.to_dict(),
        'eval': {'episodes': plan.eval_episodes, 'first_seed': plan.eval_seeds()[0],
                 'max_points': task.max_points},
        'arms': {
            'base': {**_score(base_eval), 'version': base.version, 'steps': trained.steps,
                     'expert_steps': synth.expert_steps + streamed_steps,
                     'episodes': len(demos)},
            'instant_pi': {**_score(evals['instant_pi']), 'version': pi_model.version,
                           'expert_steps': round_.expert_steps,
                           'episodes': round_.saved_corrections,
                           'finetune_steps': int(state['step']) - trained.steps},
            'demos': {**_score(evals['demos']), 'version': demos_model.version,
                      'expert_steps': control.expert_steps, 'episodes': len(control.records),
                      'finetune_steps': plan.finetune_steps},
            'finetune_only': {**_score(evals['finetune_only']), 'version': ft_model.version,
                              'expert_steps': 0, 'episodes': 0,
                              'finetune_steps': plan.finetune_steps},
        },
        'data': {
            'data_root': str(data_root),
            'synthesised_demos': len(synth.records), 'streamed_demos': len(round_.streamed),
            'demo_episodes': len(demos), 'correction_bags': len(correction_bags),
            'control_demos_root': str(out / 'control_demos'),
            'streamed': round_.streamed, **extras.get('data', {}),
        },
        'pi': {
            'phones': plan.phones, **extras.get('pi', {}), 'episodes': len(round_.episodes),
            'corrections_saved': round_.saved_corrections,
            'corrections_unsaved': round_.unsaved_corrections,
            'expert_steps': round_.expert_steps, 'budget_reached': round_.budget_reached,
            'foresights': round_.foresights, 'unmatched_foresights': round_.unmatched_foresights,
            'paced': round_.pace, 'per_episode': round_.episodes,
        },
        'trainer': {'step': int(state['step']), 'version': state.get('version'),
                    'corrections_trained': corrections_trained, 'exit_codes': codes},
        'model_versions': round_.versions,
        'latency_ms': report.latency(round_.latencies_ms, bare_ms),
    }
    plots = [trained.loss_plot,
             report.plot_losses(base_losses, {'instant_pi': pi_losses, 'demos': demos_losses,
                                              'finetune_only': ft_losses}, out / 'losses.png'),
             report.plot_latency(round_.latencies_ms, out / 'latency.png'),
             report.plot_scores(doc, out / 'scores.png')]
    doc['plots'] = [str(p) for p in plots]
    doc['timings_s'] = timer.all()
    write_atomic(out / 'report.json', json.dumps(doc, indent=1))
    return doc
