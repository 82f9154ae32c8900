"""Does the foresight's spread show where the policy would fail? Two measurements in sim.

1. **AUC.** The demo's base policy (trained here with the demo's recipe: its 150 expert
   demos, 3000 steps; or ``--checkpoint``) runs alone, without corrections, on the demo's
   held-out layouts, drawing K plans per query (the inference node's seeds and medoid).
   At every query, the label is whether the prototype's operator would take over there
   (``compare_plans`` of the medoid plan with the expert's plan from the same state); the
   predictors are the largest waypoint spread and the largest gripper disagreement over
   the compared waypoints. Their ROC AUC is reported for K = 2, 4 and 8 (the same noise:
   a smaller K's seeds are the start of a larger K's), and the curves are plotted.
2. **Operators.** The same base with two scripted operators on the same layouts: the
   prototype's (it sees the expert's plan) and one that takes over where the spread is
   above a threshold (default: the threshold of the AUC part's best Youden index at
   ``--operator-samples``). Each one's corrections finetune the base with the demo's
   recipe, and each finetuned model is scored on the held-out layouts.

    .venv/bin/python bench/foresight_uncertainty.py --out /tmp/uncertainty [--layouts 50]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robopocket_ros.dataset import DataRoot, EpisodeRecord  # noqa: E402
from robopocket_ros.demo.phases import (  # noqa: E402
    TASK,
    evaluate_checkpoint,
    finetune_arm,
    synthesise_demos,
    train_base,
)
from robopocket_ros.demo.plan import DemoPlan  # noqa: E402
from robopocket_ros.domain.actions import decode_actions  # noqa: E402
from robopocket_ros.domain.observation import Observation  # noqa: E402
from robopocket_ros.domain.trajectory import Trajectory  # noqa: E402
from robopocket_ros.foresight.uncertainty import PlanSpread, plan_spread  # noqa: E402
from robopocket_ros.inference.server import query_seeds  # noqa: E402
from robopocket_ros.policy import Checkpoint, DiffusionPolicy  # noqa: E402
from robopocket_ros.sim import SimConfig, World, collect_corrections  # noqa: E402
from robopocket_ros.sim.executor import MAX_STEPS, observe  # noqa: E402
from robopocket_ros.sim.expert import plan as expert_plan  # noqa: E402
from robopocket_ros.sim.intervention import InterventionRule, compare_plans  # noqa: E402
from robopocket_ros.sim.recording import record_segments  # noqa: E402
from robopocket_ros.sim.world import CONTROL_DT  # noqa: E402

SAMPLE_COUNTS = (2, 4, 8)
SEED = 0


def roc_auc(labels: Sequence[bool], scores: Sequence[float]) -> float:
    """The probability that a positive scores above a negative (ties count half)."""
    y = np.asarray(labels, dtype=bool)
    s = np.asarray(scores, dtype=np.float64)
    pos, neg = s[y], s[~y]
    if not len(pos) or not len(neg):
        return float('nan')
    above = (pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()
    return float(above / (len(pos) * len(neg)))


def roc_curve(labels: Sequence[bool], scores: Sequence[float]
              ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64],
                         npt.NDArray[np.float64]]:
    """False and true positive rates at every threshold (score > threshold), and those."""
    y = np.asarray(labels, dtype=bool)
    s = np.asarray(scores, dtype=np.float64)
    thresholds = np.r_[np.inf, np.unique(s)[::-1]]
    tpr = np.array([(s[y] > t).mean() if y.any() else 0.0 for t in thresholds])
    fpr = np.array([(s[~y] > t).mean() if (~y).any() else 0.0 for t in thresholds])
    return fpr, tpr, thresholds


def _spread_of(tcp: npt.NDArray[np.float64], plans: npt.NDArray[np.float32]) -> PlanSpread:
    decoded = [decode_actions(tcp, p) for p in plans]
    return plan_spread([Trajectory(poses, widths, CONTROL_DT) for poses, widths in decoded])


def measure_auc(policy: DiffusionPolicy, seeds: Sequence[int]) -> dict[int, list[tuple]]:
    """Per K, one (label, max spread, max disagreement) row per query and layout."""
    cfg, sim, rule = policy.config, SimConfig(), InterventionRule()
    reference = sim.robot_base_pose()
    worlds = [World.from_seed(int(s), sim) for s in seeds]
    rows: dict[int, list[tuple]] = {k: [] for k in SAMPLE_COUNTS}
    running, query = list(range(len(worlds))), 0
    k_max = max(SAMPLE_COUNTS)
    while running:
        query += 1
        observations = [observe(worlds[i].state, cfg.observation, reference) for i in running]
        plans = policy.sample(observations, [query_seeds(SEED, f'layout{i}', query, k_max)
                                             for i in running])
        for j, i in enumerate(running):
            state = worlds[i].state
            expert = expert_plan(state, sim.geometry)
            e_poses, e_widths = expert.window(state.tcp, state.width, cfg.pred_horizon)
            executed = None
            for k in SAMPLE_COUNTS:
                spread = _spread_of(state.tcp, plans[j, :k])
                shown = spread.foresight
                verdict = compare_plans(shown.poses[:, :3, 3], shown.widths,
                                        e_poses[:, :3, 3], e_widths, rule, spread.spread)
                n = rule.horizon
                rows[k].append((verdict.triggered, verdict.max_spread,
                                float(spread.gripper_disagreement[:n].max())))
                executed = shown
            assert executed is not None
            for step in range(cfg.exec_horizon):
                if worlds[i].state.solved or worlds[i].state.step >= MAX_STEPS:
                    break
                worlds[i].step(executed.poses[step], float(executed.widths[step]))
        running = [i for i in running
                   if not worlds[i].state.solved and worlds[i].state.step < MAX_STEPS]
    return rows


def youden_threshold(labels: Sequence[bool], scores: Sequence[float]) -> float:
    """The threshold with the largest TPR − FPR."""
    fpr, tpr, thresholds = roc_curve(labels, scores)
    best = int(np.argmax(tpr - fpr))
    return float(thresholds[best]) if np.isfinite(thresholds[best]) else float(max(scores))


def compare_operators(base: Checkpoint, demos: Sequence[EpisodeRecord], plan: DemoPlan,
                      layouts: Sequence[int], samples: int, threshold: float, out: Path
                      ) -> dict[str, dict[str, Any]]:
    """Corrections by each operator on ``layouts``, the finetuned model's score each."""
    policy = DiffusionPolicy.from_checkpoint(base, 'cpu')
    results: dict[str, dict[str, Any]] = {}
    sim = SimConfig()
    for trigger in ('expert', 'spread'):
        queries = 0

        def sample(observations: list[Observation]) -> npt.NDArray[np.float32]:
            nonlocal queries
            queries += 1
            return policy.sample(observations, [query_seeds(SEED, f'pi{j}', queries, samples)
                                                for j in range(len(observations))])

        rule = InterventionRule(trigger=trigger, spread_threshold=threshold)
        start = time.monotonic()
        run = collect_corrections(sample, policy.config.observation, layouts, sim, rule,
                                  exec_horizon=policy.config.exec_horizon, sampled=True)
        root = DataRoot(out / f'corrections_{trigger}')
        root.acquire()
        try:
            records = record_segments(root, run.segments, device='sim_phone',
                                      user='sim_operator', task=TASK,
                                      robot_base=sim.robot_base_pose(),
                                      start_ns=time.time_ns(), prefix=trigger)
        finally:
            root.release()
        checkpoint, _ = finetune_arm(base, demos, records, plan, f'pi-{trigger}')
        scored = evaluate_checkpoint(checkpoint, plan)
        results[trigger] = {
            'take_overs': len(run.segments), 'expert_steps': run.expert_steps,
            'operator_steps': sum(s.steps for s in run.scores),
            'assisted_score': round(float(np.mean([s.normalized for s in run.scores])), 4),
            'finetuned_score': round(scored.mean_score, 4),
            'finetuned_success': round(scored.success_rate, 4),
            'seconds': round(time.monotonic() - start, 1),
        }
    return results


def _plot(rows: dict[int, list[tuple]], path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    for ax, column, name in ((axes[0], 1, 'max spread'), (axes[1], 2, 'max gripper disagreement')):
        for k, table in rows.items():
            labels = [r[0] for r in table]
            scores = [r[column] for r in table]
            fpr, tpr, _ = roc_curve(labels, scores)
            ax.plot(fpr, tpr, label=f'K={k}: AUC {roc_auc(labels, scores):.3f}')
        ax.plot([0, 1], [0, 1], 'k:', lw=0.8)
        ax.set(title=f'{name} predicts a take-over', xlabel='false positive rate',
               ylabel='true positive rate')
        ax.legend(loc='lower right')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, required=True)
    parser.add_argument('--checkpoint', type=Path, help='base policy (default: train one)')
    parser.add_argument('--layouts', type=int, default=50, help='held-out layouts, AUC part')
    parser.add_argument('--pi-layouts', type=int, default=20,
                        help='layouts each operator corrects (0: skip the operator part)')
    parser.add_argument('--operator-samples', type=int, default=8, choices=SAMPLE_COUNTS)
    parser.add_argument('--spread-threshold', type=float,
                        help='metres (default: the best Youden threshold of the AUC part)')
    parser.add_argument('--quick', action='store_true',
                        help="the quick demo's recipe (a smoke run, not a measurement)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    plan = DemoPlan.quick() if args.quick else DemoPlan.default()
    demos = synthesise_demos(args.out / 'demos', plan.base_seeds(), plan, 'base').records
    checkpoint = args.checkpoint
    if checkpoint is None:
        print(f'training the base policy ({plan.base_steps} steps)', flush=True)
        checkpoint = train_base(plan, args.out / 'demos', args.out / 'base',
                                progress=False).checkpoint
    base = Checkpoint.load(checkpoint)
    start = time.monotonic()
    seeds = replace(plan, eval_episodes=args.layouts).eval_seeds()
    rows = measure_auc(DiffusionPolicy.from_checkpoint(base, 'cpu'), seeds)
    auc_s = time.monotonic() - start
    _plot(rows, args.out / 'uncertainty_roc.png')
    report: dict[str, Any] = {'bench': 'foresight_uncertainty', 'checkpoint': str(checkpoint),
                              'layouts': len(seeds), 'auc_seconds': round(auc_s, 1), 'auc': {}}
    print(f"{'K':>3}{'queries':>9}{'take-over share':>17}{'AUC spread':>12}"
          f"{'AUC gripper':>13}{'Youden thr (m)':>16}")
    for k, table in rows.items():
        labels = [r[0] for r in table]
        entry = {'queries': len(table), 'positives': int(sum(labels)),
                 'auc_spread': round(roc_auc(labels, [r[1] for r in table]), 4),
                 'auc_gripper': round(roc_auc(labels, [r[2] for r in table]), 4),
                 'youden_spread_m': round(youden_threshold(labels, [r[1] for r in table]), 4)}
        report['auc'][k] = entry
        print(f"{k:>3}{len(table):>9}{sum(labels) / len(table):>17.3f}"
              f"{entry['auc_spread']:>12.3f}{entry['auc_gripper']:>13.3f}"
              f"{entry['youden_spread_m']:>16.4f}")
    if args.pi_layouts:
        threshold = args.spread_threshold or report['auc'][args.operator_samples][
            'youden_spread_m']
        layouts = [plan.pi_seed(i) for i in range(args.pi_layouts)]
        ops = compare_operators(base, demos, plan, layouts, args.operator_samples, threshold,
                                args.out)
        base_score = evaluate_checkpoint(base, plan)
        report['operators'] = {'samples': args.operator_samples,
                               'spread_threshold_m': threshold,
                               'base_score': round(base_score.mean_score, 4),
                               'base_success': round(base_score.success_rate, 4), **ops}
        print(f'\noperators on {len(layouts)} layouts, K={args.operator_samples}, spread '
              f'threshold {threshold:.4f} m; finetuned {plan.finetune_steps} steps, scored on '
              f'{plan.eval_episodes} held-out layouts (the base scores '
              f'{base_score.mean_score:.3f} there)')
        print(f"{'trigger':<9}{'take-overs':>11}{'expert steps':>14}{'operator steps':>16}"
              f"{'assisted':>10}{'finetuned':>11}")
        for trigger, r in ops.items():
            print(f"{trigger:<9}{r['take_overs']:>11}{r['expert_steps']:>14}"
                  f"{r['operator_steps']:>16}{r['assisted_score']:>10.3f}"
                  f"{r['finetuned_score']:>11.3f}")
    (args.out / 'report.json').write_text(json.dumps(report, indent=1))
    print(json.dumps(report))


if __name__ == '__main__':
    main()
