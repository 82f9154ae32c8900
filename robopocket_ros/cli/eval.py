"""``robopocket eval``: score a policy checkpoint on simulated block sorting (paper scoring)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from robopocket_ros.cli import LiteralChoices
from robopocket_ros.cli.errors import UsageError

HELP = 'score a policy checkpoint in simulated block-sorting episodes (paper scoring)'
HELD_OUT_SEED = 1_000_000
"""First layout seed of the default evaluation range, far from the seeds demos use."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket eval``."""
    parser.add_argument('--checkpoint', required=True, help='policy checkpoint file')
    parser.add_argument('--episodes', type=int, default=50,
                        help='episodes (layouts) to run (default %(default)s)')
    parser.add_argument('--seed', type=int, default=HELD_OUT_SEED,
                        help='layout seed of the first episode, then seed+1, … (default '
                             '%(default)s)')
    parser.add_argument('--difficulty', default='normal', metavar='DIFFICULTY',
                        choices=LiteralChoices('robopocket_ros.sim', 'DifficultyName'),
                        help='layout preset: %(choices)s (default %(default)s)')
    parser.add_argument('--max-steps', type=int, default=400,
                        help='control steps (10 Hz) before an episode is cut off (default '
                             '%(default)s)')
    parser.add_argument('--exec-horizon', type=int, default=None, metavar='STEPS',
                        help="predicted steps executed before the next query (default: the "
                             "checkpoint's exec_horizon, 8)")
    parser.add_argument('--device', default='auto', metavar='DEVICE',
                        choices=LiteralChoices('robopocket_ros.policy', 'Device'),
                        help='torch device: %(choices)s (default %(default)s)')
    parser.add_argument('--threads', type=int, default=1,
                        help='torch CPU threads (default 1: on a busy CPU more threads are '
                             'slower)')
    parser.add_argument('--through-ros', action='store_true',
                        help='run the policy through ROS: policy_runner driving sim_robot, '
                             'each its own process (docs/robot.md)')
    parser.add_argument('--timeout', type=float, default=600.0,
                        help='--through-ros: seconds before the run is given up (default '
                             '%(default)s)')


def run(args: argparse.Namespace) -> int:
    """Load the checkpoint, run the episodes batched, print a table and one JSON line.

    A checkpoint that cannot be loaded, or whose policy does not fit the simulator (its
    action step, the observations it asks for), is bad input (UsageError).
    """
    from collections import Counter

    import numpy as np
    import numpy.typing as npt
    import torch

    from robopocket_ros.domain.errors import ObservationError
    from robopocket_ros.domain.observation import Observation
    from robopocket_ros.policy import Checkpoint, DiffusionPolicy, PolicyError
    from robopocket_ros.sim import (
        BLOCK_NAMES,
        CONTROL_DT,
        DIFFICULTIES,
        SimConfig,
        SimError,
        evaluate,
    )
    from robopocket_ros.sim.scoring import STAGES, block_stages

    logging.basicConfig(level=logging.INFO, format='[robopocket eval] %(message)s')
    log = logging.getLogger('robopocket.eval')
    if args.episodes < 1 or args.max_steps < 1 or args.threads < 1:
        raise UsageError('--episodes, --max-steps and --threads must be at least 1')
    torch.set_num_threads(args.threads)
    try:
        policy = DiffusionPolicy.from_checkpoint(Checkpoint.load(args.checkpoint), args.device)
    except PolicyError as exc:
        raise UsageError(f'cannot load {args.checkpoint}: {exc}') from exc
    cfg = policy.config
    exec_horizon = cfg.exec_horizon if args.exec_horizon is None else args.exec_horizon
    if not 1 <= exec_horizon <= cfg.pred_horizon:
        raise UsageError(f'--exec-horizon must be 1 … {cfg.pred_horizon} (the policy '
                         f'predicts {cfg.pred_horizon} steps), not {exec_horizon}')
    if args.through_ros and args.exec_horizon is not None:
        raise UsageError('--exec-horizon is for the in-process run; through ROS, '
                         "policy_runner's own parameters decide")
    if abs(cfg.action_dt - CONTROL_DT) > 1e-9:
        raise UsageError(f'the policy acts every {cfg.action_dt:.3f} s; the simulator steps '
                         f'every {CONTROL_DT:.3f} s')
    queries = 0

    def predict(observations: list[Observation]) -> npt.NDArray[np.float32]:
        nonlocal queries
        queries += 1
        return policy.predict(observations, seed=args.seed + queries)

    seeds = range(args.seed, args.seed + args.episodes)
    log.info('policy %s, %d episodes (seeds %d..%d), %s layouts%s', policy.version,
             args.episodes, seeds[0], seeds[-1], args.difficulty,
             ', through ROS' if args.through_ros else '')
    if args.through_ros:
        from robopocket_ros.robot.evaluation import RosEvalRequest, evaluate_through_ros

        result = evaluate_through_ros(RosEvalRequest(
            Path(args.checkpoint).resolve(), args.seed, args.episodes, args.difficulty,
            args.max_steps, args.device, args.threads,
            need_image=cfg.observation.image_size is not None, extras=cfg.observation.extras,
            timeout_s=args.timeout))
    else:
        try:
            result = evaluate(predict, cfg.observation, seeds,
                              SimConfig(difficulty=DIFFICULTIES[args.difficulty]),
                              exec_horizon=exec_horizon, max_steps=args.max_steps)
        except (ObservationError, SimError) as exc:
            raise UsageError(f'evaluation failed: {exc} (the simulator provides image, '
                             "tcp_pose, gripper and the 'sim_state', 'perceived_state' and "
                             "'object_map' extras)") from exc
    block_mean = [sum(s.block_points[i] for s in result.scores) / len(result.scores)
                  for i in range(len(BLOCK_NAMES))]
    print(f'{"episodes":<22}{len(result.scores):>8}')
    print(f'{"mean score (pts/9)":<22}{result.mean_score:>8.3f}')
    print(f'{"all 9 points":<22}{result.success_rate:>8.3f}')
    for name, points in zip(BLOCK_NAMES, block_mean, strict=True):
        print(f'{name + " block points":<22}{points:>8.2f}')
    stages = Counter(stage for score in result.scores for stage in block_stages(score))
    for stage in STAGES:
        print(f'{"blocks " + stage:<22}{stages[stage]:>8}')
    print(f'{"batched queries":<22}{result.queries:>8}')
    print(json.dumps({
        'eval': 'block_sorting', 'checkpoint': str(args.checkpoint),
        'model_version': policy.version, 'difficulty': args.difficulty,
        'episodes': len(result.scores), 'first_seed': args.seed,
        'mean_score': round(result.mean_score, 4),
        'success_rate': round(result.success_rate, 4),
        'points': [s.points for s in result.scores], 'queries': result.queries,
        'exec_horizon': exec_horizon, 'block_stages': {k: stages[k] for k in STAGES},
        'through_ros': bool(args.through_ros)}))
    return 0
