"""``robopocket cert --host IP``: a self-signed certificate for the bridge's https/wss."""

from __future__ import annotations

import argparse
from pathlib import Path

from robopocket_ros.cli.errors import UsageError

HELP = 'write a self-signed certificate for the bridge on the lab network (https for phones)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket cert``."""
    parser.add_argument('--host', required=True, action='append', metavar='IP_OR_NAME',
                        help="the bridge's address as phones reach it (repeat for more)")
    parser.add_argument('--out', type=Path, default=Path('.'),
                        help='folder for robopocket-cert.pem and robopocket-key.pem '
                             '(default: here)')
    parser.add_argument('--days', type=int, default=825,
                        help='validity in days, at most 825 (default %(default)s)')
    parser.add_argument('--force', action='store_true', help='replace existing files')


def run(args: argparse.Namespace) -> int:
    """Write the files and say how to use and trust them."""
    from robopocket_ros.web.certificate import write_certificate
    from robopocket_ros.web.errors import CertificateError

    try:
        files = write_certificate(args.out, args.host, args.days, overwrite=args.force)
    except CertificateError as exc:
        raise UsageError(str(exc)) from exc
    host = args.host[0]
    print(f'certificate: {files.cert}\nprivate key: {files.key} (keep it on this machine)\n'
          f'SHA-256 fingerprint: {files.sha256}\n\n'
          'Start the bridge with it:\n'
          f'  ros2 run robopocket_ros phone_bridge --ros-args -p bridge.tls_cert:={files.cert}'
          f' -p bridge.tls_key:={files.key}\n'
          '  (without a ROS install: .venv/bin/phone_bridge with the same --ros-args)\n\n'
          'Trust it on a phone (once), then open the link of `robopocket pair`:\n'
          f'  Android/Chrome: open https://{host}:PORT/ (bridge.port, default 8765) and '
          'accept the warning (Advanced, Proceed), or install the certificate as a CA '
          'certificate: Settings, Security, Encryption & credentials, Install a '
          'certificate.\n'
          '  iOS: AirDrop or mail the certificate to the phone, install the profile '
          '(Settings, Profile Downloaded), then enable it under Settings, General, About, '
          'Certificate Trust Settings.\n'
          'Compare the fingerprint the phone shows with the one above.')
    return 0
