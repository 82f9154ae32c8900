"""``robopocket up``: the nodes as their own processes, with their parameters from config/
(or a folder of the lab's own), and one block saying where phones, the dashboard and the
logs are."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from robopocket_ros.cli.errors import UsageError

HELP = ('start the robopocket nodes, each as its own process, and print the phone link, the '
        'dashboard link and where the logs go (Ctrl-C stops them all)')
DEFAULT_PORT = 8765


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket up``."""
    from robopocket_ros.util.launcher import ALL_NODES, NODES

    parser.add_argument('--nodes', nargs='+', default=list(ALL_NODES), choices=NODES,
                        metavar='NODE',
                        help=f'which nodes to start, of {", ".join(NODES)} (default: '
                             f'{" ".join(ALL_NODES)})')
    parser.add_argument('--data-root', default=None,
                        help='override data_root for dataset_writer and trainer')
    parser.add_argument('--params-file', type=Path, default=None, metavar='DIR',
                        help='a folder of <node>.yaml parameter files (a node without one '
                             'there takes config/<node>.yaml)')
    parser.add_argument('--token', default=None,
                        help="the bridge's pairing token (default: a random one, printed)")
    parser.add_argument('--tls-cert', type=Path, default=None, metavar='PEM',
                        help='serve https/wss with this certificate (robopocket cert)')
    parser.add_argument('--tls-key', type=Path, default=None, metavar='PEM',
                        help='the private key of --tls-cert')
    parser.add_argument('--host', default=None,
                        help="the bridge's interface (default: its parameter file's, "
                             '0.0.0.0 in config/)')
    parser.add_argument('--port', type=int, default=None,
                        help=f"the bridge's port (default: its parameter file's, "
                             f'{DEFAULT_PORT} in config/)')
    parser.add_argument('--log-dir', type=Path, default=None, metavar='DIR',
                        help='one <node>.log per node here (default: all on this terminal)')


def _bridge_overrides(args: argparse.Namespace) -> dict[str, str]:
    if (args.tls_cert is None) != (args.tls_key is None):
        raise UsageError('--tls-cert and --tls-key go together')
    for path in (args.tls_cert, args.tls_key):
        if path is not None and not path.is_file():
            raise UsageError(f'{path} is not a file')
    if args.port is not None and not 0 <= args.port <= 65535:
        raise UsageError(f'--port must be 0 … 65535, not {args.port}')
    overrides = {'bridge.token': args.token}
    if args.tls_cert is not None:
        overrides['bridge.tls_cert'] = str(args.tls_cert.resolve())
        overrides['bridge.tls_key'] = str(args.tls_key.resolve())
    if args.host is not None:
        overrides['bridge.host'] = args.host
    if args.port is not None:
        overrides['bridge.port'] = str(args.port)
    return overrides


def _bridge_setting(path: Path, key: str, default: object) -> object:
    import yaml

    try:
        doc = yaml.safe_load(path.read_text(encoding='utf8'))
        return next(iter(doc.values()))['ros__parameters']['bridge'].get(key, default)
    except (OSError, UnicodeDecodeError, yaml.YAMLError, AttributeError, KeyError,
            StopIteration, TypeError):
        return default


def start_block(args: argparse.Namespace, bridge_file: Path | None) -> str:
    """What the lab needs once the nodes run: the phone and dashboard links, the logs."""
    from robopocket_ros.web import phone_url
    from robopocket_ros.web.pairing import lan_address

    lines = ['', '=' * 72]
    if bridge_file is not None:
        host = args.host or str(_bridge_setting(bridge_file, 'host', '0.0.0.0'))
        port = args.port if args.port is not None else int(
            str(_bridge_setting(bridge_file, 'port', DEFAULT_PORT)))
        tls = args.tls_cert is not None or bool(_bridge_setting(bridge_file, 'tls_cert', ''))
        reach = lan_address() if host in ('0.0.0.0', '::', '') else host
        link = phone_url(reach, port, args.token, tls=tls)
        base = link.split('/?')[0].split('/#')[0]
        lines += [f'phone link:  {link}',
                  f'             (robopocket pair --token {args.token} --port {port} '
                  f'{"" if tls else "--http "}prints it as a QR code with a device name)',
                  f'dashboard:   {base}/dashboard#token={args.token}',
                  f'token:       {args.token}']
        if not tls:
            lines.append('             plain http: phones give no camera or AR on http; '
                         'robopocket cert, then --tls-cert/--tls-key')
    where = args.log_dir.resolve() if args.log_dir is not None else 'this terminal'
    lines += [f'logs:        {where}', f'nodes:       {" ".join(args.nodes)}',
              'Ctrl-C stops every node.', '=' * 72]
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    """Start the nodes, print the start block, supervise them until Ctrl-C or one exits."""
    import secrets

    from robopocket_ros.util.launcher import DATA_ROOT_NODES, Supervisor, default_spec

    if args.params_file is not None and not args.params_file.is_dir():
        raise UsageError(f'--params-file {args.params_file} is not a folder of <node>.yaml')
    args.token = args.token or secrets.token_urlsafe(16)
    bridge = _bridge_overrides(args)
    logging.basicConfig(level=logging.INFO, format='[robopocket up] %(message)s')
    specs = []
    for name in args.nodes:
        overrides = dict(bridge) if name == 'phone_bridge' else {}
        if args.data_root and name in DATA_ROOT_NODES:
            overrides['data_root'] = args.data_root
        specs.append(default_spec(name, overrides, args.params_file))
    bridge_file = next((s.params_file for s in specs if s.name == 'phone_bridge'), None)
    supervisor = Supervisor(specs, log_dir=args.log_dir)
    supervisor.start()
    print(start_block(args, bridge_file), flush=True)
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
