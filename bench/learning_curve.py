"""Learning curves of the offline base policy: what limits it (docs/learning.md).

For every observation kind (``--obs``) and demo count (``--demos``), one cell: offline IL
with the demo's recipe (``DemoPlan.policy_config`` / ``train_config``: U-Net 32/64/128,
clean-sample prediction, LR 1e-3 cosine over ``--max-steps``, EMA, batch 64) on the first
N of the training demos, the held-out validation loss every ``--validate-every`` steps
and a stop once it has stopped falling (``--patience`` validations without a 1 % gain),
then:

- the score on ``--layouts`` held-out evaluation layouts (the study's ``EVAL_SEED`` range,
  used for nothing but this score), its point histogram and where each block ended
  (``sim.scoring.block_stages``: not reached, not grasped, not placed, wrong box, out of
  order, sorted);
- the action error of sampled chunks on the held-out validation demos (TCP position,
  gripper width, open/closed agreement).

``<obs>+mlp`` passes the observation through a low-dim MLP (2 × 256, Mish) before it
conditions the U-Net (``PolicyConfig.low_dim_mlp``); without it the observation reaches
the U-Net's FiLM layers through one Mish and one Linear each.

``sim_positions`` is a diagnostic, not a policy input a phone could give: ``sim_state`` with
its task-state values (held, in own box, next block, gripper closed) zeroed in training and
in evaluation, i.e. the exact positions of every object, always in view. Between it,
``sim_state`` and the detector observations it separates what the task state adds from
what noise, dropouts and the field of view take away.

Layouts: training demos ``TRAIN_SEED + i``, validation demos ``VALIDATION_SEED + i``,
evaluation ``EVAL_SEED + i``: three disjoint ranges. The expert's own score on the same
evaluation layouts is the limit every cell is compared with.

    .venv/bin/python bench/learning_curve.py --out DIR [--obs perceived_state sim_state]
        [--demos 150 300 600 1200] [--worker 0/2]

Run it in as many processes as there are cores, each with the same arguments (or
``--worker k/n``: every n-th cell from the k-th): they share DIR, each takes the next cell
nobody has claimed (``DIR/<obs>-<N>.claim``), and the demos are synthesised once, under a
lock. A finished cell is ``DIR/<obs>-<N>.json`` and is skipped on a rerun; a claim without
its JSON after an interruption is cleared with ``--reclaim``. Once every
cell is there, ``DIR/report.json``, ``DIR/curves.png`` (validation curves) and
``DIR/scores.png`` (score against demos) are written and the table printed.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import logging
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import torch

from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.demo.phases import synthesise_demos
from robopocket_ros.demo.plan import EVAL_SEED, DemoPlan
from robopocket_ros.policy import Checkpoint, DiffusionPolicy
from robopocket_ros.policy.normalizer import Normalizer
from robopocket_ros.sim import GRIP_THRESHOLD, ExpertPolicy, SimConfig, evaluate
from robopocket_ros.sim.scoring import STAGES, block_stages, first_close_summary
from robopocket_ros.training import train
from robopocket_ros.training.trainer import Trainer
from robopocket_ros.training.validation import HeldOut, action_error, flattened_at

TRAIN_SEED = 2_000_000
VALIDATION_SEED = 3_000_000
VALIDATION_DEMOS = 100
LOG = logging.getLogger('learning_curve')


SIM_STATE_FLAGS = [10 + i for i in (3, 4, 8, 9, 13, 14, 24, 25, 26, 27, 28)]
"""Low-dim columns of SIM_STATE_SPEC (TCP pose 9, width 1, then sim_state) that hold task
state: per block held and in-own-box, the next block one-hot, gripper closed."""
NEXT_BLOCK = [10 + i for i in (24, 25, 26, 27)]
"""The columns of the next block to sort (one-hot red, green, blue, done)."""
MASKED = {'sim_positions': ('sim_state', SIM_STATE_FLAGS),
          'sim_positions_next': ('sim_state', [c for c in SIM_STATE_FLAGS
                                                if c not in NEXT_BLOCK])}
"""Diagnostic kinds: (the observation kind they train on, the low-dim columns zeroed).
``sim_positions_next`` keeps the next-block one-hot of the task state and zeroes the rest
(held, in own box, gripper closed): whether knowing the target is what the task state
gives."""


MLP_SUFFIX = '+mlp'
MLP = (256, 256)
"""``<obs>+mlp``: the same observation through a low-dim MLP of these widths
(``PolicyConfig.low_dim_mlp``) before it conditions the U-Net."""


def _kind(obs: str) -> str:
    base = obs.removesuffix(MLP_SUFFIX)
    return MASKED[base][0] if base in MASKED else base


def _plan(obs: str) -> DemoPlan:
    return DemoPlan.default(obs=_kind(obs))  # type: ignore[arg-type]


def _policy_config(obs: str) -> Any:
    config = _plan(obs).policy_config()
    return config.with_(low_dim_mlp=MLP) if obs.endswith(MLP_SUFFIX) else config


def _masked(obs: str) -> list[int]:
    base = obs.removesuffix(MLP_SUFFIX)
    return MASKED[base][1] if base in MASKED else []


def demo_records(out: Path, obs: str, name: str, first_seed: int, count: int) -> list[Any]:
    """The ``count`` expert demos of ``obs`` from layout ``first_seed`` on, synthesised
    once into ``out/data-<obs>-<name>`` (under a lock shared by the workers)."""
    kind = _kind(obs)
    root = out / f'data-{kind}-{name}'
    with (out / '.synth.lock').open('w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = root / '.done'
        if not done.exists():
            if root.exists():
                import shutil
                shutil.rmtree(root)
            started = time.monotonic()
            synthesise_demos(root, range(first_seed, first_seed + count), _plan(kind), name)
            done.write_text(f'{time.monotonic() - started:.1f}\n')
            LOG.info('synthesised %d %s demos of %s in %.0f s', count, name, obs,
                     time.monotonic() - started)
    records = DataRoot(root).episodes(kind='demo')
    return sorted(records, key=lambda r: r.meta.episode_id)[:count]


def run_cell(out: Path, obs: str, demos: int, max_demos: int, args: argparse.Namespace
             ) -> dict[str, Any]:
    plan = _plan(obs)
    policy_config = _policy_config(obs)
    spec = policy_config.observation
    train_records = demo_records(out, obs, 'train', TRAIN_SEED, max_demos)[:demos]
    val_records = demo_records(out, obs, 'validation', VALIDATION_SEED, VALIDATION_DEMOS)
    masked = _masked(obs)
    data = SampleDataset(train_records, spec, policy_config.pred_horizon,
                         policy_config.action_dt)
    val = SampleDataset(val_records, spec, policy_config.pred_horizon, policy_config.action_dt)
    for dataset in (data, val):
        dataset.low_dim[:, masked] = 0.0
    held = HeldOut.of(val)
    config = plan.train_config().with_(steps=args.max_steps, validate_every=args.validate_every,
                                       patience=args.patience, seed=0)
    torch.manual_seed(0)
    started = time.monotonic()
    ckpt_path = out / f'{obs}-{demos}.ckpt'
    result = train(data, Normalizer.from_stats(data.stats()), policy_config, config,
                   ckpt_path, progress=False, version_prefix=f'curve-{obs}-{demos}',
                   held_out=held)
    train_s = time.monotonic() - started
    checkpoint = Checkpoint.load(ckpt_path)
    trainer = Trainer.resume(checkpoint, config, config.steps, 'cpu')
    error = action_error(trainer, held, GRIP_THRESHOLD)
    return {
        'obs': obs, 'demos': demos, 'samples': len(data), 'held_out_samples': held.samples,
        'steps': result.steps, 'converged': result.converged,
        'flattened_at': flattened_at(result.validation) if result.validation else None,
        'best_validation': min((v for _, v in result.validation), default=None),
        'validation': [list(p) for p in result.validation],
        'final_train_loss': result.final_loss,
        'action_error': {'position_m': error.position_m, 'width_m': error.width_m,
                         'grip_agreement': error.grip_agreement},
        'train_s': round(train_s, 1), 'steps_per_s': round(result.steps / train_s, 2),
        **score_cell(out, obs, demos, args.layouts),
    }


def score_cell(out: Path, obs: str, demos: int, layouts: int) -> dict[str, Any]:
    """A cell's checkpoint on the evaluation layouts: score, points histogram, block
    stages and how far its first close missed (``sim.scoring.first_close_summary``)."""
    spec = _policy_config(obs).observation
    masked = _masked(obs)
    policy = DiffusionPolicy.from_checkpoint(Checkpoint.load(out / f'{obs}-{demos}.ckpt'),
                                             'cpu')
    queries = 0

    def predict(observations: list[Any]) -> Any:
        nonlocal queries
        queries += 1
        for o in observations:
            o.low_dim[masked] = 0.0
        return policy.predict(observations, seed=queries)

    started = time.monotonic()
    config = SimConfig()
    scored = evaluate(predict, spec, list(range(EVAL_SEED, EVAL_SEED + layouts)), config,
                      exec_horizon=policy.config.exec_horizon)
    stages = Counter(stage for s in scored.scores for stage in block_stages(s))
    return {
        'score': scored.mean_score, 'success_rate': scored.success_rate,
        'scores': [s.normalized for s in scored.scores],
        'points_histogram': [sum(1 for s in scored.scores if s.points == p) for p in range(10)],
        'block_stages': {stage: stages.get(stage, 0) for stage in STAGES},
        'first_close': first_close_summary(scored.scores, config.difficulty.grasp_tolerance),
        'eval_s': round(time.monotonic() - started, 1),
    }


def expert_limit(out: Path, layouts: int) -> dict[str, Any]:
    """The scripted expert on the evaluation layouts: score and first-close miss."""
    path = out / 'expert.json'
    if not path.exists() or 'first_close' not in json.loads(path.read_text()):
        spec = _plan('sim_state').spec()
        config = SimConfig()
        result = evaluate(ExpertPolicy(spec), spec, range(EVAL_SEED, EVAL_SEED + layouts),
                          config)
        path.write_text(json.dumps({
            'score': result.mean_score,
            'first_close': first_close_summary(result.scores,
                                               config.difficulty.grasp_tolerance)}))
    return dict(json.loads(path.read_text()))


def summarise(out: Path, cells: list[dict[str, Any]], limit: dict[str, Any]) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    expert = float(limit['score'])
    kinds = sorted({c['obs'] for c in cells})
    columns = min(3, len(kinds))
    rows = -(-len(kinds) // columns)
    fig = Figure(figsize=(5 * columns, 3.5 * rows), dpi=100)
    FigureCanvasAgg(fig)
    for k, obs in enumerate(kinds):
        ax = fig.add_subplot(rows, columns, k + 1)
        for c in sorted((c for c in cells if c['obs'] == obs), key=lambda c: c['demos']):
            ax.plot([p[0] for p in c['validation']], [p[1] for p in c['validation']],
                    'o-', ms=2, label=f"{c['demos']} demos (flat at {c['flattened_at']})")
        ax.set_yscale('log')
        ax.set_xlabel('training step')
        ax.set_ylabel('held-out validation loss')
        ax.set_title(obs)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(out / 'curves.png'))
    fig = Figure(figsize=(6, 4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for obs in kinds:
        row = sorted((c for c in cells if c['obs'] == obs), key=lambda c: c['demos'])
        ax.plot([c['demos'] for c in row], [c['score'] for c in row], 'o-', label=obs)
    ax.axhline(expert, ls='--', color='grey', label=f'scripted expert {expert:.2f}')
    ax.set_xscale('log')
    ax.set_xlabel('expert demos')
    ax.set_ylabel('score (points / 9), held-out layouts')
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(out / 'scores.png'))
    (out / 'report.json').write_text(json.dumps({'expert': expert, 'expert_first_close':
                                                  limit.get('first_close'), 'cells': cells},
                                                 indent=1))
    print(f"{'obs':18} {'demos':>5} {'steps':>6} {'flat@':>6} {'val':>7} {'score':>6} "
          f"{'pos err':>8} {'grip ok':>7} {'1st close miss':>15}  stages "
          f"({', '.join(STAGES)})")
    for c in sorted(cells, key=lambda c: (c['obs'], c['demos'])):
        stages = ' '.join(str(c['block_stages'][s]) for s in STAGES)
        print(f"{c['obs']:18} {c['demos']:5d} {c['steps']:6d} {c['flattened_at']!s:>6} "
              f"{c['best_validation']:7.4f} {c['score']:6.3f} "
              f"{c['action_error']['position_m'] * 100:6.2f}cm "
              f"{c['action_error']['grip_agreement']:7.3f} {_miss(c.get('first_close')):>15}"
              f"  {stages}")
    print(f"scripted expert on the same layouts: {expert:.3f}, first close "
          f"{_miss(limit.get('first_close'))}")


def _miss(summary: dict[str, Any] | None) -> str:
    """``median / p90 cm (share ≤ tolerance)`` of a first-close summary."""
    if not summary or not summary.get('episodes'):
        return '-'
    return (f"{summary['median_m'] * 100:.1f}/{summary['p90_m'] * 100:.1f}cm "
            f"({summary['within_tolerance']:.2f})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, required=True)
    parser.add_argument('--obs', nargs='+', default=['perceived_state', 'sim_state'])
    parser.add_argument('--demos', nargs='+', type=int, default=[150, 300, 600, 1200])
    parser.add_argument('--max-steps', type=int, default=16000)
    parser.add_argument('--validate-every', type=int, default=500)
    parser.add_argument('--patience', type=int, default=4)
    parser.add_argument('--layouts', type=int, default=200)
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--worker', default='0/1', help='k/n: run every n-th cell from k')
    parser.add_argument('--summary', action='store_true',
                        help='only write the report of the cells finished so far')
    parser.add_argument('--reclaim', action='store_true',
                        help='clear the claims of unfinished cells (after an interruption)')
    parser.add_argument('--rescore', action='store_true',
                        help='score the finished cells that lack the first-close miss again '
                             'from their checkpoints (training figures kept)')
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format='%(asctime)s %(name)s: %(message)s')
    torch.set_num_threads(args.threads)
    k, n = (int(v) for v in args.worker.split('/'))
    args.out.mkdir(parents=True, exist_ok=True)
    cells = [(obs, d) for d in sorted(args.demos) for obs in args.obs]
    if args.reclaim:
        for obs, demos in cells:
            if not (args.out / f'{obs}-{demos}.json').exists():
                (args.out / f'{obs}-{demos}.claim').unlink(missing_ok=True)
    for i, (obs, demos) in enumerate(cells):
        path = args.out / f'{obs}-{demos}.json'
        if args.rescore and i % n == k and path.exists():
            cell = json.loads(path.read_text())
            if 'first_close' not in cell:
                fresh = score_cell(args.out, obs, demos, args.layouts)
                LOG.info('cell %s, %d demos rescored: %.3f (was %.3f), first close %s', obs,
                         demos, fresh['score'], cell['score'], _miss(fresh['first_close']))
                path.write_text(json.dumps({**cell, **fresh}))
            continue
        if args.summary or i % n != k or path.exists():
            continue
        try:
            (args.out / f'{obs}-{demos}.claim').open('x').close()
        except FileExistsError:
            continue
        LOG.info('cell %s, %d demos: training', obs, demos)
        cell = run_cell(args.out, obs, demos, max(args.demos), args)
        path.write_text(json.dumps(cell))
        LOG.info('cell %s, %d demos: %d steps (flat at %s), score %.3f, %.0f s',
                 obs, demos, cell['steps'], cell['flattened_at'], cell['score'],
                 cell['train_s'] + cell['eval_s'])
    done = [json.loads((args.out / f'{o}-{d}.json').read_text()) for o, d in cells
            if (args.out / f'{o}-{d}.json').exists()]
    if len(done) == len(cells) or (args.summary and done):
        summarise(args.out, done, expert_limit(args.out, args.layouts))
    else:
        print(f'{len(done)} of {len(cells)} cells finished; rerun to resume')
    return 0


if __name__ == '__main__':
    sys.exit(main())
