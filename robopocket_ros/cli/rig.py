"""``robopocket rig marker OUT.png``: the printable marker that aligns a rig's two phones."""

from __future__ import annotations

import argparse
from pathlib import Path

from robopocket_ros.cli import LiteralChoices
from robopocket_ros.cli.errors import UsageError

HELP = 'two-phone rigs: write the printable ArUco marker that aligns their AR worlds'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket rig``."""
    parser.add_argument('action', choices=('marker',),
                        help='marker: write the marker page as a PNG to print')
    parser.add_argument('out', type=Path, help='the PNG file to write')
    parser.add_argument('--size-mm', type=float, default=100.0,
                        help='side of the black square when printed (default %(default)s)')
    parser.add_argument('--dictionary', default='DICT_4X4_50', metavar='DICT',
                        choices=LiteralChoices('robopocket_ros.rig.marker', 'ArucoDictionary'),
                        help='OpenCV ArUco dictionary: %(choices)s (default %(default)s)')
    parser.add_argument('--id', type=int, default=0, help='marker id (default %(default)s)')
    parser.add_argument('--dpi', type=int, default=300,
                        help='print resolution, stored in the PNG (default %(default)s)')
    parser.add_argument('--force', action='store_true', help='replace an existing OUT')


def run(args: argparse.Namespace) -> int:
    """Write the page and say how to print it and which parameters to give the aligner."""
    from robopocket_ros.rig import MarkerSpec, RigError
    from robopocket_ros.rig.printable import printable_marker
    from robopocket_ros.util.atomic import write_atomic

    if args.out.exists() and not args.force:
        raise UsageError(f'{args.out} exists (use --force to replace it)')
    try:
        spec = MarkerSpec(args.dictionary, args.id, args.size_mm / 1000.0)
        png = printable_marker(spec, args.dpi)
    except RigError as exc:
        raise UsageError(str(exc)) from exc
    write_atomic(args.out, png)
    print(f'{args.out}: {spec.dictionary} id {spec.marker_id}, black square '
          f'{args.size_mm:g} mm at {args.dpi} dpi.\n'
          'Print it at 100 % (actual size, not "fit to page") on matte paper, check the scale '
          'bar with a ruler, and fix it flat where both phones see it. Give the aligner the '
          'measured side:\n'
          f'  ros2 run robopocket_ros rig_aligner --ros-args -p marker.size_m:=<measured m> '
          f'-p marker.dictionary:={spec.dictionary} -p marker.marker_id:={spec.marker_id}\n'
          '  (without a ROS install: .venv/bin/rig_aligner with the same --ros-args)')
    return 0
