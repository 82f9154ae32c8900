"""``robopocket demo``: the whole RoboPocket loop on one machine, with simulated phones."""

from __future__ import annotations

import argparse
import logging

from robopocket_ros.cli import LiteralChoices
from robopocket_ros.cli.errors import UsageError


def add_pacing(parser: argparse.ArgumentParser) -> None:
    """``--paced`` and ``--pace-rate`` (the demo's and the study's)."""
    parser.add_argument('--paced', action='store_true',
                        help='paced mode: the simulated operators wait so that the trainer '
                             'makes R steps per second of collection (the report labels it '
                             'PACED); default: real time')
    parser.add_argument('--pace-rate', type=float, default=None, metavar='R',
                        help='R of paced mode (implies --paced; default 10)')


def pace_rate(args: argparse.Namespace) -> float:
    """The paced mode's rate the options ask for (0: real time)."""
    if args.pace_rate is not None:
        return float(args.pace_rate)
    if not args.paced:
        return 0.0
    from robopocket_ros.demo.plan import PACE_RATE

    return PACE_RATE

TASKS = ('block_sorting', 'bimanual')
HELP = ('the whole RoboPocket loop on this machine with simulated phones: base demos, base '
        'policy, instant PI through the real nodes, controls, report (docs/demo.md)')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket demo``."""
    parser.add_argument('--task', default='block_sorting', choices=TASKS,
                        help="'block_sorting' (one arm) or 'bimanual' (two-arm rigs: a bar "
                             "into a bag, simulated rigs of two phones; --obs state only)")
    parser.add_argument('--quick', action='store_true',
                        help='a ≤ 3 minute smoke run of every phase (tiny sizes, scores ≈ 0)')
    parser.add_argument('--out', default='robopocket_demo',
                        help='output directory (must not hold an earlier run\'s data)')
    parser.add_argument('--seed', type=int, default=0,
                        help='0..999: changes the demo and PI layouts and the torch seeds')
    parser.add_argument('--eval-seed', type=int, default=None,
                        help='first held-out evaluation layout (default 1000000); every '
                             'evaluation layout stays below the training ones (2000000)')
    parser.add_argument('--budget', type=int, default=None, metavar='B',
                        help='expert effort B of the PI round and of every control, in '
                             'expert-controlled control steps (default 2200; --quick: 200)')
    parser.add_argument('--finetune-steps', type=int, default=None, metavar='F',
                        help='finetuning steps F of the trainer and of every control '
                             '(default 1100; --quick: 100)')
    add_pacing(parser)
    parser.add_argument('--obs', default='state', metavar='OBS',
                        choices=LiteralChoices('robopocket_ros.demo.plan', 'ObsKind'),
                        help="policy input, each with TCP pose + gripper: 'sim_state' "
                             "(alias 'state', the privileged sim extra; CPU minutes), "
                             "'perceived_state' (a simulated wrist-camera detector), "
                             "'object_map' (the detector's outputs remembered in the "
                             "phone's SLAM world; CPU minutes), 'object_map_relations' (that "
                             "map and what the phone reads off it: a block in its box, a "
                             "block between the fingers) or 'image' (camera; needs a GPU)")
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')


def run(args: argparse.Namespace) -> int:
    """Run the demo; print the report and one final JSON line. Ctrl-C stops every node.

    A bad ``--seed`` is bad input (UsageError); a phase that fails raises its error (exit 1).
    """
    import signal
    from pathlib import Path

    from robopocket_ros.demo import DemoError, DemoPlan, run_demo
    from robopocket_ros.demo.bimanual import run_bimanual_demo
    from robopocket_ros.demo.bimanual_plan import BimanualDemoPlan
    from robopocket_ros.demo.report import summary_line, table
    from robopocket_ros.demo.run import check_out_dir

    def terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt        # SIGTERM stops the nodes like Ctrl-C does

    signal.signal(signal.SIGTERM, terminate)
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:    # started in the background
        signal.signal(signal.SIGINT, signal.default_int_handler)
    logging.basicConfig(level=logging.INFO, format='%(asctime)s [robopocket demo] %(message)s',
                        datefmt='%H:%M:%S')
    log = logging.getLogger('robopocket.demo')
    kind = BimanualDemoPlan if args.task == 'bimanual' else DemoPlan
    try:
        extra: dict[str, float] = {} if args.eval_seed is None else {
            'eval_first': args.eval_seed}
        if pace_rate(args):
            extra['pace_rate'] = pace_rate(args)
        if args.budget is not None:
            extra['budget'] = args.budget
        if args.finetune_steps is not None:
            extra['finetune_steps'] = args.finetune_steps
        plan = (kind.quick if args.quick else kind.default)(seed=args.seed, obs=args.obs,
                                                            **extra)
        out = Path(args.out).expanduser().resolve()
        check_out_dir(out)
    except DemoError as exc:
        raise UsageError(str(exc)) from exc
    try:
        if isinstance(plan, BimanualDemoPlan):
            doc = run_bimanual_demo(plan, out, progress=not args.no_progress)
        else:
            doc = run_demo(plan, out, progress=not args.no_progress)
    except KeyboardInterrupt:
        log.info('Ctrl-C: every node was stopped; what was recorded stays in %s', args.out)
        return 130
    print(table(doc))
    print(summary_line(doc))
    return 0
