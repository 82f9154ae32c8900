"""``robopocket export``: recorded episodes as a LeRobot v3.0 dataset or a UMI zarr file."""

from __future__ import annotations

import argparse
from pathlib import Path

from robopocket_ros.cli import LiteralChoices, whole_number
from robopocket_ros.cli.errors import UsageError

MAX_FPS = 30
"""The phone's camera rate: a faster export would only repeat frames."""
HELP = 'export recorded episodes as a LeRobot v3.0 dataset or a UMI replay buffer'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket export``."""
    parser.add_argument('format', choices=('lerobot', 'umi'),
                        help='lerobot: a LeRobot v3.0 dataset folder; umi: a UMI replay '
                             'buffer (zarr format 2 in a zip file, e.g. OUT.zarr.zip)')
    parser.add_argument('data_root', help='the dataset directory to read')
    parser.add_argument('out', help='where to write (must not exist unless --force)')
    parser.add_argument('--kind', default='all', metavar='KIND',
                        choices=('all', *LiteralChoices('robopocket_ros.domain.events',
                                                        'EpisodeKind')),
                        help='only this kind of episode: %(choices)s (default all)')
    parser.add_argument('--task', help='only episodes of this task')
    parser.add_argument('--outcome', metavar='OUTCOME',
                        choices=LiteralChoices('robopocket_ros.domain.events', 'Outcome'),
                        help='only episodes labelled with this outcome: %(choices)s')
    parser.add_argument('--tag', action='append', default=[], metavar='TAG',
                        help='only episodes carrying this tag (repeat: all of them)')
    parser.add_argument('--include-incomplete', action='store_true',
                        help='also export episodes saved incomplete')
    parser.add_argument('--fps', type=whole_number(1, MAX_FPS), default=10,
                        help=f'export rate, whole steps per second, 1 … {MAX_FPS} (the '
                             'phone\'s camera rate; default 10, the policy\'s)')
    parser.add_argument('--no-video', action='store_true',
                        help='lerobot: store camera frames as images in the parquet files '
                             'instead of MP4 videos')
    parser.add_argument('--repo-id', default='robopocket/dataset',
                        help='lerobot: the repo_id written into the dataset card')
    parser.add_argument('--image-size', type=whole_number(1, 2048), default=224,
                        help='umi: side of the square camera0_rgb frames, 1 … 2048 '
                             '(default 224)')
    parser.add_argument('--no-verify', action='store_true',
                        help='skip reading the export back and comparing every frame with '
                             'the episodes before it is moved into place')
    parser.add_argument('--force', action='store_true', help='replace an existing OUT')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')


def run(args: argparse.Namespace) -> int:
    """Export the selected episodes; 0 on success."""
    from robopocket_ros.dataset import DataRoot
    from robopocket_ros.export.source import ExportSummary, Selection

    root = DataRoot(args.data_root)
    if not root.root.is_dir():
        raise UsageError(f'data root {root.root} does not exist')
    out = Path(args.out)
    if out.exists() and not args.force:
        raise UsageError(f'{out} exists: choose another output or pass --force to replace it')
    selection = Selection(kind=None if args.kind == 'all' else args.kind, task=args.task,
                          outcome=args.outcome, tags=tuple(args.tag),
                          include_incomplete=args.include_incomplete)
    records = selection.records(root)
    if not records:
        raise UsageError(f'no episode in {root.root} matches the filters')
    summary: ExportSummary
    if args.format == 'lerobot':
        from robopocket_ros.export.lerobot import LeRobotOptions, export_lerobot
        summary = export_lerobot(records, out, LeRobotOptions(
            fps=args.fps, video=not args.no_video, repo_id=args.repo_id, force=args.force,
            progress=not args.quiet, verify=not args.no_verify))
    else:
        from robopocket_ros.export.umi import UmiOptions, export_umi
        summary = export_umi(records, out, UmiOptions(
            fps=args.fps, image_size=args.image_size, force=args.force,
            progress=not args.quiet, verify=not args.no_verify))
    for episode_id, why in summary.skipped:
        print(f'skipped {episode_id}: {why}')
    print(f'exported {summary.episodes} episode(s), {summary.frames} frames, '
          f'{summary.bytes / 1e6:.1f} MB in {summary.seconds:.1f} s to {summary.out}')
    return 0
