"""One ``robopocket demo --task bimanual`` run: the single-arm demo's phases for the two-arm
bagging task, with simulated rigs (two phones each) instead of phones (docs/demo.md,
*Bimanual demo*). The report has the single-arm demo's form, plus the rigs' devices."""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from robopocket_ros.atomic import write_atomic
from robopocket_ros.dataset import DataRoot
from robopocket_ros.demo import bimanual_phases as rig_phases
from robopocket_ros.demo import phases, report
from robopocket_ros.demo.bimanual_plan import BimanualDemoPlan
from robopocket_ros.demo.run import Timer, _score, _timed, check_out_dir, run_pi_arm
from robopocket_ros.policy import Checkpoint

LOG = logging.getLogger(__name__)


def run_bimanual_demo(plan: BimanualDemoPlan, out: Path, env: Mapping[str, str] | None = None,
                      progress: bool = True) -> dict[str, Any]:
    """Run every phase into ``out``; returns the report (also written to report.json)."""
    import torch

    check_out_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    data_root = out / 'data'
    timer = Timer()
    torch.set_num_threads(plan.base_threads)

    # 1. base rig demos, synthesised; 2. base policy; 3. its score --------------------------
    synth = _timed(timer, 'synthesise_base_demos', lambda: rig_phases.synthesise_rig_demos(
        data_root, plan.base_seeds(), 'base'))
    LOG.info('%d base rig demos (%d expert steps) in %s', len(synth.records),
             synth.expert_steps, data_root)
    trained = _timed(timer, 'train_base', lambda: phases.train_base(
        plan, data_root, out / 'base.ckpt', progress))
    if trained.interrupted:
        raise KeyboardInterrupt
    base = Checkpoint.load(trained.checkpoint)
    base_eval = _timed(timer, 'eval_base', lambda: rig_phases.evaluate_rig_checkpoint(
        base, plan))
    LOG.info('base policy %s: score %.3f on %d layouts', base.version, base_eval.mean_score,
             len(base_eval.scores))

    # 4.-6. the running system: streamed rig demos, instant PI, the trainer's last step -----
    pi = run_pi_arm(plan, data_root, trained.checkpoint, trained.steps, out / 'logs', env,
                    timer, round_fn=rig_phases.rig_round)
    round_, state, pi_model, codes = pi.round, pi.state, pi.model, pi.exit_codes
    bare_ms = phases.bare_model_ms(pi_model)
    torch.set_num_threads(plan.base_threads)
    pi_model.save(out / 'instant_pi.ckpt')

    root = DataRoot(data_root)
    demos = root.episodes(kind='demo', status='complete')
    correction_bags = root.episodes(kind='correction')
    trained_on = set(state.get('episodes', []))

    # 7. controls at the same expert effort and the same finetuning steps -------------------
    control = _timed(timer, 'synthesise_control_demos', lambda: rig_phases.synthesise_rig_demos(
        out / 'control_demos', rig_phases.control_seeds(
            plan, max(plan.budget, round_.expert_steps)), 'control'))
    controls = _timed(timer, 'finetune_controls', lambda: phases.finetune_controls(
        trained.checkpoint, demos, control.records, plan, out))
    models = {'instant_pi': pi_model, 'demos': controls['demos'][0],
              'finetune_only': controls['finetune_only'][0]}

    # 8. evaluation of every arm on the same layouts ----------------------------------------
    with timer.phase('eval_arms'):
        evals = {name: rig_phases.evaluate_rig_checkpoint(model, plan)
                 for name, model in models.items()}
    streamed_steps = sum(int(d['steps']) for d in round_.streamed)  # type: ignore[call-overload]
    finetuned = {'instant_pi': int(state['step']) - trained.steps,
                 'demos': plan.finetune_steps, 'finetune_only': plan.finetune_steps}
    effort = {'instant_pi': (round_.expert_steps, round_.saved_corrections),
              'demos': (control.expert_steps, len(control.records)), 'finetune_only': (0, 0)}
    doc: dict[str, Any] = {
        'out': str(out), 'task': 'bimanual', 'plan': plan.to_dict(),
        'eval': {'episodes': plan.eval_episodes, 'first_seed': plan.eval_seeds()[0],
                 'max_points': 4},
        'arms': {
            'base': {**_score(base_eval), 'version': base.version, 'steps': trained.steps,
                     'expert_steps': synth.expert_steps + streamed_steps,
                     'episodes': len(demos)},
            **{name: {**_score(evals[name]), 'version': models[name].version,
                      'expert_steps': effort[name][0], 'episodes': effort[name][1],
                      'finetune_steps': finetuned[name]} for name in models},
        },
        'data': {
            'data_root': str(data_root),
            'synthesised_demos': len(synth.records), 'streamed_demos': len(round_.streamed),
            'demo_episodes': len(demos), 'correction_bags': len(correction_bags),
            'control_demos_root': str(out / 'control_demos'), 'streamed': round_.streamed,
            'rigs': {rig: list(devices) for rig, devices in sorted(
                {(r.meta.rig, r.meta.devices) for r in correction_bags})},
        },
        'pi': {
            'phones': plan.phones, 'rigs': plan.rigs, 'episodes': len(round_.episodes),
            'corrections_saved': round_.saved_corrections,
            'corrections_unsaved': round_.unsaved_corrections,
            'expert_steps': round_.expert_steps, 'budget_reached': round_.budget_reached,
            'foresights': round_.foresights, 'unmatched_foresights': round_.unmatched_foresights,
            'per_episode': round_.episodes,
        },
        'trainer': {'step': int(state['step']), 'version': state.get('version'),
                    'corrections_trained': sum(r.meta.episode_id in trained_on
                                               for r in correction_bags),
                    'exit_codes': codes},
        'model_versions': round_.versions,
        'latency_ms': report.latency(round_.latencies_ms, bare_ms),
    }
    base_losses = list((base.training or {}).get('losses', []))
    pi_losses = list((pi_model.training or {}).get('losses', []))[trained.steps:]
    plots = [trained.loss_plot,
             report.plot_losses(base_losses, {'instant_pi': pi_losses,
                                              'demos': controls['demos'][1],
                                              'finetune_only': controls['finetune_only'][1]},
                                out / 'losses.png'),
             report.plot_latency(round_.latencies_ms, out / 'latency.png'),
             report.plot_scores(doc, out / 'scores.png')]
    doc['plots'] = [str(p) for p in plots]
    doc['timings_s'] = timer.all()
    write_atomic(out / 'report.json', json.dumps(doc, indent=1))
    return doc
