"""The study's report: ``report.json``, a table, ``scores.png`` and one final JSON line.

Everything is computed from the unit records on disk, so a resumed study reports exactly
what an uninterrupted one would.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from robopocket_ros.demo.report import _figure
from robopocket_ros.sim.scoring import MAX_POINTS
from robopocket_ros.study.arms import arm_names
from robopocket_ros.study.errors import StudyError
from robopocket_ros.study.plan import StudyPlan
from robopocket_ros.study.stats import bootstrap
from robopocket_ros.study.units import StudyDir
from robopocket_ros.util.atomic import write_atomic

DIFFERENCES = {'pi_minus_demos_b': ('instant_pi', 'demos_x1'),
               'pi_minus_demos_2b': ('instant_pi', 'demos_x2')}
LABELS = {'base': 'base policy', 'instant_pi': 'instant PI @B (nodes)',
          'finetune_only': 'finetune only', 'offline_pi': 'offline PI @B (frozen base)'}
STATISTICS = ('paired bootstrap: resample the seeds with replacement, then the layouts '
              'with replacement within each drawn seed, the same draws for every arm; '
              'percentile interval')


def label(arm: str) -> str:
    """An arm's name in tables and plots."""
    return LABELS.get(arm) or f"extra demos @{arm.removeprefix('demos_x')}B"


def _record(store: StudyDir, obs: str, seed: int, unit: str) -> dict[str, Any]:
    record = store.done(obs, seed, unit)
    if record is None:
        raise StudyError(f'unit {obs}/seed-{seed}/{unit} has not finished: rerun the study')
    return record


def _obs_report(plan: StudyPlan, store: StudyDir, obs: str) -> dict[str, Any]:
    names = arm_names(plan.multipliers)
    seeds = plan.seed_list()
    records = {seed: {a: _record(store, obs, seed, f'arm_{a}') for a in names}
               for seed in seeds}
    scores = {a: [[p / MAX_POINTS for p in records[s][a]['points']] for s in seeds]
              for a in names}
    intervals = bootstrap(scores, DIFFERENCES, reps=plan.bootstrap_reps,
                          seed=plan.bootstrap_seed)
    arms_doc: dict[str, Any] = {}
    for a in names:
        per_seed = [{'seed': s, **{k: records[s][a][k] for k in (
            'score', 'expert_steps', 'operator_steps', 'episodes', 'finetune_steps',
            'version', 'checkpoint')}} for s in seeds]
        arms_doc[a] = {
            'score': intervals[a].to_dict(),
            'expert_steps': float(np.mean([r['expert_steps'] for r in per_seed])),
            'operator_steps': float(np.mean([r['operator_steps'] for r in per_seed])),
            'per_seed': per_seed,
        }
    diffs = {name: intervals[name].to_dict() for name in DIFFERENCES}
    two_b, one_b = diffs['pi_minus_demos_2b'], diffs['pi_minus_demos_b']
    claims = {
        'pi_at_least_demos_2b': {
            'claim': 'PI@B ≥ demos@2B (the paper\'s 2× data efficiency)',
            'holds': two_b['mean'] >= 0,
            'interval_above_0': two_b['low'] > 0, 'interval_below_0': two_b['high'] < 0,
            'difference': two_b},
        'pi_above_demos_b': {
            'claim': 'the 95 % interval of PI@B − demos@B is above 0',
            'holds': one_b['low'] > 0, 'difference': one_b},
    }
    first = plan.arm_plan(obs, seeds[0]).eval_seeds()[0]
    return {'seeds': seeds, 'layouts_per_seed': plan.arm.eval_episodes,
            'first_layout_of_first_seed': first, 'arms': arms_doc, 'differences': diffs,
            'claims': claims}


def build(plan: StudyPlan, store: StudyDir) -> dict[str, Any]:
    """The report of a finished study (every arm unit's record must exist)."""
    return {
        'out': str(store.root), 'fingerprint': plan.fingerprint(), 'plan': plan.to_dict(),
        'statistics': {'method': STATISTICS, 'level': 0.95, 'reps': plan.bootstrap_reps,
                       'rng_seed': plan.bootstrap_seed,
                       'score': 'mean normalised score (points / 9) over seeds and layouts'},
        'effort': {'expert_steps': 'expert-controlled control steps the arm added',
                   'operator_steps': 'every control step the operator spent: following the '
                                     'policy plus expert steps (demos: their expert steps)',
                   'B': plan.arm.budget,
                   'E': 'max(B, the PI arm\'s saved expert steps), per seed: demos@kB get '
                        'k·E, offline PI collects E'},
        'obs': {obs: _obs_report(plan, store, obs) for obs in plan.obs},
    }


def plot(doc: Mapping[str, Any], path: Path) -> Path:
    """Score against effort (expert steps | operator steps) per obs, with 95 % intervals."""
    obs_kinds = list(doc['obs'])
    fig = _figure(11.0, 4.0 * len(obs_kinds))
    for row, obs in enumerate(obs_kinds):
        arms_doc = doc['obs'][obs]['arms']
        for col, measure in enumerate(('expert_steps', 'operator_steps')):
            ax = fig.add_subplot(len(obs_kinds), 2, 2 * row + col + 1)
            demos = [a for a in arms_doc if a.startswith('demos_x')]
            for group in ([a for a in arms_doc if a not in demos], demos):
                for a in group:
                    arm = arms_doc[a]
                    s = arm['score']
                    ax.errorbar([arm[measure]], [s['mean']], yerr=[[s['mean'] - s['low']],
                                                               [s['high'] - s['mean']]],
                                fmt='o' if a in demos else 's', capsize=3,
                                label=f"{label(a)}: {s['mean']:.3f}")
            ax.plot([arms_doc[a][measure] for a in demos],
                    [arms_doc[a]['score']['mean'] for a in demos], color='grey', lw=0.8)
            ax.set_xlabel(f"added {measure.replace('_', ' ')} (mean over seeds)")
            ax.set_ylabel('mean score (points / 9)')
            ax.set_title(f"{obs}: {len(doc['obs'][obs]['seeds'])} seeds × "
                         f"{doc['obs'][obs]['layouts_per_seed']} layouts, 95 % intervals")
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(str(path))
    return path


def table(doc: Mapping[str, Any]) -> str:
    """The human-readable report."""
    lines = [f"robopocket study {doc['fingerprint']}: {doc['statistics']['method']}, "
             f"{doc['statistics']['reps']} replicates"]
    for obs, part in doc['obs'].items():
        lines += ['', f"obs {obs}: {len(part['seeds'])} seeds × {part['layouts_per_seed']} "
                      'layouts (each seed its own)',
                  f"{'arm':<30}{'score':>8}{'95 % interval':>18}{'expert steps':>14}"
                  f"{'operator steps':>16}"]
        for a, arm in part['arms'].items():
            s = arm['score']
            lines.append(f"{label(a):<30}{s['mean']:>8.3f}{'':>3}[{s['low']:.3f}, "
                         f"{s['high']:.3f}]{arm['expert_steps']:>14.0f}"
                         f"{arm['operator_steps']:>16.0f}")
        for name, d in part['differences'].items():
            lines.append(f"{name}: {d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]")
        for claim in part['claims'].values():
            lines.append(f"claim \"{claim['claim']}\": "
                         f"{'holds' if claim['holds'] else 'does NOT hold'}")
    lines += ['', f"wall time {doc['wall_s']:.0f} s this run; written: {doc['out']}/report.json,"
                  f" {', '.join(doc['plots'])}"]
    return '\n'.join(lines)


def summary_line(doc: Mapping[str, Any]) -> str:
    """The final JSON line: per obs, each arm's score and the claims."""
    return json.dumps({'study': doc['fingerprint'], **{
        obs: {**{f'{a}_score': arm['score']['mean'] for a, arm in part['arms'].items()},
              **{name: d['mean'] for name, d in part['differences'].items()},
              **{name: c['holds'] for name, c in part['claims'].items()}}
        for obs, part in doc['obs'].items()}, 'wall_s': round(doc['wall_s'], 1)})


def write(plan: StudyPlan, store: StudyDir, wall_s: float) -> dict[str, Any]:
    """Build the report, plot it, write ``report.json``; returns it."""
    doc = build(plan, store)
    doc['plots'] = [str(plot(doc, store.root / 'scores.png'))]
    doc['wall_s'] = round(wall_s, 1)
    write_atomic(store.root / 'report.json', json.dumps(doc, indent=1))
    return doc
