"""``robopocket episodes``: list recorded episodes, rebuild the index, recover a data root."""

from __future__ import annotations

import argparse
import json

from robopocket_ros.cli import LiteralChoices, UsageError

HELP = 'list recorded episodes; rebuild the index or recover a crashed data root'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket episodes``."""
    parser.add_argument('action', nargs='?', default='list',
                        choices=('list', 'rebuild-index', 'recover'),
                        help='list (default); rebuild-index: rewrite index.jsonl from the '
                             'bags; recover: finalise or quarantine what a crash left in '
                             '.incoming/ (not while a dataset_writer runs on the root)')
    parser.add_argument('--data-root', default='~/robopocket_data', help='dataset directory')
    parser.add_argument('--kind', metavar='KIND',
                        choices=LiteralChoices('robopocket_ros.events', 'EpisodeKind'),
                        help='only this kind: %(choices)s')
    parser.add_argument('--task', help='only this task')
    parser.add_argument('--device', help='only episodes of this device')
    parser.add_argument('--user', help='only episodes of this user')
    parser.add_argument('--status', metavar='STATUS',
                        choices=LiteralChoices('robopocket_ros.dataset.meta', 'EpisodeStatus'),
                        help='only this status: %(choices)s')
    parser.add_argument('--json', action='store_true', help='one JSON object per line')


def run(args: argparse.Namespace) -> int:
    """Do the action; 0 on success. A data root that does not exist is bad input
    (UsageError); one that is busy or unreadable raises DatasetError (exit 1)."""
    from robopocket_ros.dataset import DataRoot

    root = DataRoot(args.data_root)
    if not root.root.is_dir():
        raise UsageError(f'data root {root.root} does not exist')
    if args.action == 'list':
        records = root.episodes(kind=args.kind, task=args.task, device=args.device,
                                user=args.user, status=args.status)
        for record in records:
            m = record.meta
            if args.json:
                print(json.dumps(record.announcement()))
            else:
                print(f'{m.episode_id:44s} {m.kind:10s} {m.status:10s} '
                      f'{m.frames:6d} frames {m.invalid_frames:5d} invalid  '
                      f'{m.duration_s:7.1f} s  {m.task or "-"}  {m.user or "-"}')
        if not args.json:
            print(f'{len(records)} episode(s) in {root.root}')
        return 0
    report = root.acquire()
    try:
        if args.action == 'rebuild-index':
            print(f'indexed {len(root.rebuild_index())} episode(s) in {root.index_path}')
        for record in report.recovered:
            print(f'recovered {record.meta.episode_id}: {record.meta.frames} frames, '
                  f'{record.meta.status}')
        for episode_id, where, reason in report.quarantined:
            print(f'quarantined {episode_id} ({reason}): {where}')
    finally:
        root.release()
    return 0
