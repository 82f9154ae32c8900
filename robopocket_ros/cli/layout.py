"""``robopocket layout``: the shipped Foxglove layout for one device."""

from __future__ import annotations

import argparse
from pathlib import Path

from robopocket_ros.cli.errors import UsageError

HELP = ('write the Foxglove layout (image, 3D with the virtual robot, gripper plot, '
        'validity) for one device, to import in Foxglove (Layouts, Import from file)')
LAYOUT_FILE = 'foxglove-layout.json'
LAYOUT_DEVICE = 'pocket_left'
"""The device the shipped layout is drawn for."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket layout``."""
    parser.add_argument('--device', default=LAYOUT_DEVICE,
                        help=f'the device whose topics it shows (default {LAYOUT_DEVICE}; '
                             'the demo\'s phones are sim_pocket_1 … sim_pocket_4)')
    parser.add_argument('--out', type=Path, default=None,
                        help='the file to write (default: print it)')
    parser.add_argument('--force', action='store_true', help='replace an existing --out')


def run(args: argparse.Namespace) -> int:
    """Write or print the layout with the device's name in every topic and frame."""
    from robopocket_ros.util.atomic import write_atomic
    from robopocket_ros.util.paths import config_file
    from robopocket_ros.wire.topics import DEVICE_NAME_PATTERN

    if not DEVICE_NAME_PATTERN.fullmatch(args.device):
        raise UsageError(f'{args.device!r} is not a device name '
                         f'({DEVICE_NAME_PATTERN.pattern})')
    text = config_file(LAYOUT_FILE).read_text(encoding='utf8').replace(LAYOUT_DEVICE,
                                                                      args.device)
    if args.out is None:
        print(text, end='')
        return 0
    if args.out.exists() and not args.force:
        raise UsageError(f'{args.out} exists: pass --force to replace it')
    write_atomic(args.out, text.encode())
    print(f'{args.out}: the Foxglove layout of {args.device} (Layouts, Import from file)')
    return 0
