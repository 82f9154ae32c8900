"""``robopocket study``: the data-efficiency study (instant PI against its controls at
several effort levels, many seeds, bootstrap intervals), resumable."""

from __future__ import annotations

import argparse
import logging

from robopocket_ros.cli.demo import add_pacing, pace_rate
from robopocket_ros.cli.errors import UsageError

HELP = ('the data-efficiency study: instant PI through the real nodes against extra demos '
        'at 1/2/4× the effort, finetune only and offline PI, over seeds with bootstrap '
        'intervals; rerun the same command to resume (docs/study.md)')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket study``."""
    parser.add_argument('--quick', action='store_true',
                        help='a CI-sized smoke run (one seed, state, tiny sizes, scores ≈ 0)')
    parser.add_argument('--seeds', type=int, default=None,
                        help='how many seeds, from --seed-start on (default 5; --quick: 1)')
    parser.add_argument('--seed-start', type=int, default=0,
                        help='first seed: the study runs seeds S … S+N-1 (default 0)')
    parser.add_argument('--eval-seed', type=int, default=None,
                        help='the k-th seed is scored on layouts from E + k·10000 on '
                             '(default 1000000: the layouts of the published table)')
    parser.add_argument('--obs', nargs='+', default=None, metavar='OBS',
                        help='observation kinds (default: object_map state, '
                             "of those the demo knows; --quick: state); 'image' needs a GPU")
    parser.add_argument('--device', default='cpu', choices=('cpu', 'cuda'),
                        help='torch device of finetuning and of the inference and trainer '
                             'nodes (base training and evaluation use CUDA when present)')
    add_pacing(parser)
    parser.add_argument('--out', required=True,
                        help='study directory; rerun with the same options to resume')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')
    parser.add_argument('--stop-after', type=int, default=None, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Run or resume the study; print the report and one final JSON line. Ctrl-C stops every
    node; finished units stay (exit 130)."""
    import signal
    from pathlib import Path

    from robopocket_ros.study import StudyError, StudyPlan, StudyStopped, run_study
    from robopocket_ros.study.report import summary_line, table
    from robopocket_ros.study.units import StudyDir

    def terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt        # SIGTERM stops the nodes like Ctrl-C does

    signal.signal(signal.SIGTERM, terminate)
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:    # started in the background
        signal.signal(signal.SIGINT, signal.default_int_handler)
    logging.basicConfig(level=logging.INFO,
                        format='%(asctime)s [robopocket study] %(message)s', datefmt='%H:%M:%S')
    log = logging.getLogger('robopocket.study')
    changes: dict[str, object] = {}
    if args.seeds is not None:
        changes['seeds'] = args.seeds
    if args.obs is not None:
        changes['obs'] = tuple(args.obs)
    changes['seed_start'] = args.seed_start
    if args.eval_seed is not None:
        changes['eval_seed'] = args.eval_seed
    try:
        plan = (StudyPlan.quick if args.quick else StudyPlan.default)(**changes).with_device(
            args.device).with_pace(pace_rate(args))
        out = Path(args.out).expanduser().resolve()
        StudyDir(out).check(plan)
    except StudyError as exc:
        raise UsageError(str(exc)) from exc
    try:
        doc = run_study(plan, out, progress=not args.no_progress, stop_after=args.stop_after)
    except StudyStopped:
        log.info('stopped after %d finished units as asked; rerun the same command to go on',
                 args.stop_after)
        return 0
    except KeyboardInterrupt:
        log.info('interrupted: every node was stopped; finished units stay in %s (rerun the '
                 'same command to go on)', out)
        return 130
    print(table(doc))
    print(summary_line(doc))
    return 0
