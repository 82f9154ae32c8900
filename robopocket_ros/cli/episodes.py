"""``robopocket episodes``: list recorded episodes; label, delete and restore them; rebuild
the index, recover a data root."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from robopocket_ros.cli import LiteralChoices
from robopocket_ros.cli.errors import UsageError

if TYPE_CHECKING:
    from robopocket_ros.dataset import DataRoot, EpisodeRecord

HELP = ('list recorded episodes; label, delete or restore one; rebuild the index or recover '
        'a crashed data root')
EDITS = ('label', 'delete', 'restore')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket episodes``."""
    parser.add_argument('action', nargs='?', default='list',
                        choices=('list', 'info', *EDITS, 'trash', 'rebuild-index',
                                 'recover'),
                        help='list (default); info ID: what the bag holds (what `ros2 bag '
                             'info` prints, and its robopocket metadata); '
                             'label ID: set its outcome, add or remove tags; '
                             'delete ID: move it into trash/; restore ID: back from trash/; '
                             'trash: list trash/ (these work while a dataset_writer runs); '
                             'rebuild-index: rewrite index.jsonl from the bags; recover: '
                             'finalise or quarantine what a crash left in .incoming/ (not '
                             'while a dataset_writer runs on the root)')
    parser.add_argument('episode', nargs='?', metavar='ID',
                        help='the episode id (info, label, delete, restore)')
    parser.add_argument('--data-root', default='~/robopocket_data', help='dataset directory')
    parser.add_argument('--kind', metavar='KIND',
                        choices=LiteralChoices('robopocket_ros.domain.events', 'EpisodeKind'),
                        help='only this kind: %(choices)s')
    parser.add_argument('--task', help='only this task')
    parser.add_argument('--device', help='only episodes of this device')
    parser.add_argument('--user', help='only episodes of this user')
    parser.add_argument('--status', metavar='STATUS',
                        choices=LiteralChoices('robopocket_ros.dataset.meta', 'EpisodeStatus'),
                        help='only this status: %(choices)s')
    parser.add_argument('--outcome', choices=('success', 'failure', 'none'),
                        help='list: only episodes with this outcome (none: without one); '
                             'label: set it (none: clear it)')
    parser.add_argument('--tag', action='append', default=[], metavar='TAG',
                        help='list: only episodes carrying this tag; label: add it '
                             '(repeatable)')
    parser.add_argument('--untag', action='append', default=[], metavar='TAG',
                        help='label: remove this tag (repeatable)')
    parser.add_argument('--json', action='store_true', help='one JSON object per line')


def run(args: argparse.Namespace) -> int:
    """Do the action; 0 on success. A data root that does not exist is bad input
    (UsageError); one that is busy or unreadable raises DatasetError (exit 1)."""
    from robopocket_ros.dataset import DataRoot

    root = DataRoot(args.data_root)
    if not root.root.is_dir():
        raise UsageError(f'data root {root.root} does not exist')
    if args.action in EDITS:
        return _edit(root, args)
    if args.action == 'info':
        return _info(root, args)
    if args.action in ('list', 'trash'):
        if args.action == 'list':
            records = root.episodes(kind=args.kind, task=args.task, device=args.device,
                                    user=args.user, status=args.status, outcome=args.outcome,
                                    tags=args.tag)
        else:
            from robopocket_ros.dataset.catalogue import labels
            records = labels.trash(root)
        for record in records:
            _print(record, args.json)
        if not args.json:
            where = root.root if args.action == 'list' else root.trash_dir
            print(f'{len(records)} episode(s) in {where}')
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


def _edit(root: DataRoot, args: argparse.Namespace) -> int:
    """label, delete or restore one episode; an unknown id or a bad tag is bad input."""
    from robopocket_ros.dataset.catalogue import labels
    from robopocket_ros.dataset.errors import UnknownEpisodeError
    from robopocket_ros.domain.errors import EventError

    if not args.episode:
        raise UsageError(f'episodes {args.action} needs an episode ID')
    try:
        if args.action == 'label':
            outcome = labels.KEEP if args.outcome is None else \
                None if args.outcome == 'none' else args.outcome
            meta = labels.label(root, args.episode, outcome=outcome, add_tags=args.tag,
                                remove_tags=args.untag)
            print(f'{meta.episode_id}: outcome {meta.outcome or "-"}, '
                  f'tags {",".join(meta.tags) or "-"}')
        elif args.action == 'delete':
            print(f'moved {args.episode} to {labels.delete(root, args.episode)}')
        else:
            print(f'restored {labels.restore(root, args.episode).path}')
    except (UnknownEpisodeError, EventError) as exc:
        raise UsageError(str(exc)) from exc
    return 0


def _info(root: DataRoot, args: argparse.Namespace) -> int:
    """Print one bag's rosbag2 summary and its robopocket metadata."""
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    from robopocket_ros.dataset.errors import UnknownEpisodeError

    if not args.episode:
        raise UsageError('episodes info needs an episode ID')
    try:
        record = root.episode(args.episode)
    except UnknownEpisodeError as exc:
        raise UsageError(str(exc)) from exc
    try:
        with Reader(record.path) as reader:
            files = sorted(p.name for p in record.path.iterdir() if p.is_file())
            size = sum((record.path / f).stat().st_size for f in files)
            print(f'Files:        {", ".join(files)}\n'
                  f'Bag size:     {size / 1e6:.1f} MB\n'
                  f'Duration:     {reader.duration / 1e9:.3f} s\n'
                  f'Start:        {reader.start_time} ns\n'
                  f'End:          {reader.end_time} ns\n'
                  f'Messages:     {reader.message_count}\n'
                  'Topics:')
            for c in sorted(reader.connections, key=lambda c: c.topic):
                print(f'  {c.topic}  {c.msgtype}  {c.msgcount} msgs')
    except ReaderError as exc:
        raise UsageError(f'cannot read the bag of {args.episode}: {exc}') from exc
    if args.json:
        print(json.dumps(record.announcement()))
    else:
        m = record.meta
        print(f'Robopocket:   {m.kind}, {m.status}{f" ({m.reason})" if m.reason else ""}, '
              f'device {m.device}, user {m.user or "-"}, task {m.task or "-"}, '
              f'{m.frames} frames ({m.invalid_frames} invalid), model {m.model_version or "-"}, '
              f'outcome {m.outcome or "-"}, tags {",".join(m.tags) or "-"}')
    return 0


def _print(record: EpisodeRecord, as_json: bool) -> None:
    m = record.meta
    if as_json:
        print(json.dumps(record.announcement()))
    else:
        print(f'{m.episode_id:44s} {m.kind:10s} {m.status:10s} '
              f'{m.frames:6d} frames {m.invalid_frames:5d} invalid  '
              f'{m.duration_s:7.1f} s  {m.task or "-"}  {m.user or "-"}  '
              f'{m.outcome or "-"}  {",".join(m.tags) or "-"}')
