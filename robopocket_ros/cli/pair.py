"""``robopocket pair``: the link (and QR code) that opens the web phone on a phone."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from robopocket_ros.cli.errors import UsageError

if TYPE_CHECKING:
    from robopocket_ros.bridge.credentials import CredentialStore

HELP = ("print the web phone's link for a bridge, with its QR code for a phone's camera; "
        'issue, rotate or revoke a device\'s own token')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket pair``."""
    parser.add_argument('--host', default=None,
                        help="the bridge's address as phones reach it (default: this "
                             "machine's address on its default network)")
    parser.add_argument('--port', type=int, default=None,
                        help='the bridge port (default: from --params, else 8765)')
    parser.add_argument('--token', default=None,
                        help="the bridge's pairing token (default: from --params)")
    parser.add_argument('--params', type=Path, default=None, metavar='YAML',
                        help="the bridge's ROS parameter file: port, token and TLS from it")
    parser.add_argument('--device', default='',
                        help='device name the phone uses; with a credentials file (and no '
                             '--token): issue that device a new token of its own (an old one '
                             'stops working) and print its link')
    parser.add_argument('--user', default='', help='who holds the phone')
    parser.add_argument('--credentials', type=Path, default=None, metavar='FILE',
                        help="the bridge's per-device credentials file (its "
                             'bridge.credentials; default: from --params)')
    parser.add_argument('--revoke', default=None, metavar='DEVICE',
                        help="remove DEVICE's credential: its live session closes (4013) "
                             'within a second and its token opens none')
    parser.add_argument('--task', default='', help='task description for its takes')
    parser.add_argument('--http', action='store_true',
                        help='plain http (a bridge without certificate; a phone grants '
                             'camera and AR only over https or on localhost)')
    parser.add_argument('--synthetic', action='store_true',
                        help='a link for a laptop: synthetic camera motion, no AR')
    parser.add_argument('--no-qr', action='store_true', help='print the link only')


def run(args: argparse.Namespace) -> int:
    """Print the link, then its QR code."""
    import segno

    from robopocket_ros.web import phone_url
    from robopocket_ros.web.errors import PairingError
    from robopocket_ros.web.pairing import bridge_address_from_params, lan_address

    port, token, tls, credentials = 8765, args.token, not args.http, args.credentials
    if args.params is not None:
        try:
            address = bridge_address_from_params(args.params)
        except PairingError as exc:
            raise UsageError(str(exc)) from exc
        port, token = address.port, token or address.token
        tls = address.tls and not args.http
        credentials = credentials or (Path(address.credentials) if address.credentials
                                      else None)
    if args.revoke is not None:
        return _revoke(credentials, args.revoke)
    if credentials is not None and args.device and not args.token:
        token = _issue(credentials, args.device, args.user)
    if args.port is not None:
        port = args.port
    if not token:
        raise UsageError('the token is needed: --token T, --params BRIDGE_YAML, or '
                         '--credentials FILE with --device NAME')
    if not 1 <= port <= 65535:
        raise UsageError(f'--port must be 1 … 65535, not {port}')
    url = phone_url(args.host or lan_address(), port, token, tls=tls, device=args.device,
                    user=args.user, task=args.task, synthetic=args.synthetic)
    print(url)
    if not args.no_qr:
        segno.make(url, error='m').terminal(out=sys.stdout, compact=True)
    return 0


def _store(credentials: Path) -> CredentialStore:
    from robopocket_ros.bridge.credentials import CredentialStore

    return CredentialStore(credentials)


def _issue(credentials: Path, device: str, user: str) -> str:
    """A new token of ``device``'s own in the credentials file."""
    from robopocket_ros.bridge.errors import BridgeError

    try:
        token = _store(credentials).issue(device, user)
    except (BridgeError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    print(f'{device}: a new token of its own is in {credentials} (for {user or "no one named"}); '
          'a token it had before opens no session now', file=sys.stderr)
    return token


def _revoke(credentials: Path | None, device: str) -> int:
    from robopocket_ros.bridge.errors import BridgeError

    if credentials is None:
        raise UsageError('--revoke needs the credentials file: --credentials FILE or --params '
                         'BRIDGE_YAML with bridge.credentials')
    try:
        had = _store(credentials).revoke(device)
    except (BridgeError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    if not had:
        raise UsageError(f'{credentials} holds no credential for {device!r}')
    print(f'{device}: revoked; a bridge reading {credentials} closes its session within a second')
    return 0
