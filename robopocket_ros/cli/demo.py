"""``robopocket demo``: the whole RoboPocket loop on one machine."""

from __future__ import annotations

import argparse
import importlib.util
import logging

HELP = 'run the RoboPocket system on this machine (Ctrl-C stops it)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket demo``."""
    parser.add_argument('--quick', action='store_true', help='a short smoke run')
    parser.add_argument('--out', default='robopocket_demo', help='output directory')


def run(args: argparse.Namespace) -> int:
    """Start every node that this installation has and supervise them until Ctrl-C."""
    from robopocket_ros.launcher import ALL_NODES, Supervisor, default_spec

    logging.basicConfig(level=logging.INFO, format='[robopocket demo] %(message)s')
    names = [n for n in ALL_NODES if importlib.util.find_spec(f'nodes.{n}') is not None]
    supervisor = Supervisor([default_spec(n) for n in names])
    supervisor.start()
    logging.info('running %s; Ctrl-C stops', ', '.join(names) or 'no nodes yet')
    try:
        if names:
            name, code = supervisor.wait()
            logging.error('%s exited with code %d', name, code)
            return code or 1
        import time

        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        logging.info('Ctrl-C: stopping')
        return 0
    finally:
        supervisor.stop()
