"""``robopocket up``: every node as its own process, with its parameters from config/."""

from __future__ import annotations

import argparse
import logging

HELP = 'start every robopocket node as its own process (Ctrl-C stops them all)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket up``."""
    from robopocket_ros.util.launcher import ALL_NODES

    parser.add_argument('--nodes', nargs='+', default=list(ALL_NODES), choices=ALL_NODES,
                        help='which nodes to start (default: all)')
    parser.add_argument('--data-root', default=None,
                        help='override data_root for dataset_writer and trainer')


def run(args: argparse.Namespace) -> int:
    """Start the nodes and supervise them until Ctrl-C or one of them exits."""
    from robopocket_ros.util.launcher import DATA_ROOT_NODES, Supervisor, default_spec

    logging.basicConfig(level=logging.INFO, format='[robopocket up] %(message)s')
    specs = []
    for name in args.nodes:
        overrides = {}
        if args.data_root and name in DATA_ROOT_NODES:
            overrides['data_root'] = args.data_root
        specs.append(default_spec(name, overrides))
    supervisor = Supervisor(specs)
    supervisor.start()
    try:
        name, code = supervisor.wait()
        logging.error('%s exited with code %d: stopping the others', name, code)
        return code or 1
    except KeyboardInterrupt:
        logging.info('Ctrl-C: stopping every node')
        return 0
    finally:
        codes = supervisor.stop()
        logging.info('stopped: %s', codes)
