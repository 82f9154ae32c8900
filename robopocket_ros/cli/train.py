"""``robopocket train``: offline imitation learning from a data root into one checkpoint."""

from __future__ import annotations

import argparse

from robopocket_ros.cli import LiteralChoices
from robopocket_ros.cli.errors import UsageError

HELP = 'train a diffusion policy on the episodes under DATA_ROOT (offline IL)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket train``."""
    parser.add_argument('data_root', metavar='DATA_ROOT', help='dataset directory (episodes/)')
    parser.add_argument('--out', required=True, metavar='CHECKPOINT',
                        help='checkpoint file to write (saved periodically, atomically)')
    parser.add_argument('--steps', type=int, default=None,
                        help='optimisation steps (default: train.steps of the config, or the '
                             "paper's 600 epochs)")
    parser.add_argument('--resume', action='store_true',
                        help='continue from --out (weights, EMA, optimizer, step)')
    parser.add_argument('--config', metavar='YAML', default=None,
                        help='YAML with policy: and train: sections (docs/policy.md)')
    parser.add_argument('--device', default='auto', metavar='DEVICE',
                        choices=LiteralChoices('robopocket_ros.policy', 'Device'),
                        help='torch device: %(choices)s (default %(default)s)')
    parser.add_argument('--task', default=None, help='only episodes of this task')
    parser.add_argument('--kind', default=None, metavar='KIND',
                        choices=LiteralChoices('robopocket_ros.domain.events', 'EpisodeKind'),
                        help='only this kind: %(choices)s')
    parser.add_argument('--outcome', choices=('success', 'failure', 'none'),
                        help='only episodes labelled with this outcome (none: unlabelled)')
    parser.add_argument('--tag', action='append', default=[], metavar='TAG',
                        help='only episodes carrying this tag (repeatable: all of them)')
    parser.add_argument('--include-incomplete', action='store_true',
                        help='also train on episodes marked incomplete')
    parser.add_argument('--validation', metavar='DATA_ROOT', default=None,
                        help='held-out episodes (another data root, the same filters): their '
                             'validation loss is scored every train.validate_every steps '
                             '(default 500) and training stops once train.patience (default '
                             '4) validations in a row did not lower it by 1 %%')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')


def run(args: argparse.Namespace) -> int:
    """Train; 0 on success, 130 when interrupted (a checkpoint is saved).

    A config, data root or checkpoint the training cannot use is bad input (UsageError).
    """
    import logging

    from robopocket_ros.policy import PolicyError
    from robopocket_ros.training import TrainingError, load_config, train_data_root

    logging.basicConfig(level=logging.INFO, format='[robopocket train] %(message)s')
    if args.steps is not None and args.steps < 1:
        raise UsageError(f'--steps must be positive, got {args.steps}')
    try:
        policy_config, train_config = load_config(args.config)
        if args.steps is not None:
            train_config = train_config.with_(steps=args.steps)
        if args.validation is not None:
            train_config = train_config.with_(
                validate_every=train_config.validate_every or 500,
                patience=train_config.patience or 4)
        result = train_data_root(
            args.data_root, args.out, policy_config, train_config, resume=args.resume,
            device=args.device, progress=not args.no_progress, task=args.task,
            kind=args.kind, include_incomplete=args.include_incomplete, outcome=args.outcome,
            tags=args.tag, validation_root=args.validation)
    except (TrainingError, PolicyError) as exc:
        raise UsageError(str(exc)) from exc
    print(f'checkpoint {result.checkpoint} (version {result.version}), {result.steps} steps, '
          f'loss {result.final_loss:.4f}; loss curve {result.loss_plot}')
    if result.validation:
        best_step, best = min(result.validation, key=lambda point: point[1])
        print(f'held-out validation loss {best:.4f} at step {best_step}'
              + ('; stopped: it stopped falling' if result.converged else ''))
    return 130 if result.interrupted else 0
