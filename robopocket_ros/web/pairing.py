"""What ``robopocket pair`` needs: the bridge's settings from its parameter file and the
address phones on the lab network reach this machine at."""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from robopocket_ros.web.errors import PairingError

TEST_NET = '192.0.2.1'
"""A documentation address (RFC 5737): connecting a UDP socket to it sends nothing and
tells which local address the default route would use."""



@dataclass(frozen=True)
class BridgeAddress:
    """What a phone needs to know about a bridge."""

    port: int
    token: str
    """The pairing token ('' when the file sets none but names a credentials file)."""
    tls: bool
    credentials: str = ''
    """The per-device credentials file the bridge reads ('' for none)."""


def bridge_address_from_params(path: Path) -> BridgeAddress:
    """Port, token, TLS and credentials file of a phone_bridge ROS parameter file
    (``bridge.port``, ``bridge.token``, ``bridge.tls_cert``, ``bridge.credentials``; the
    file's first node entry)."""
    try:
        data: Any = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise PairingError(f'cannot read the parameter file {path}: {exc}') from exc
    shape = ('a ROS parameter file looks like `phone_bridge: {ros__parameters: {bridge: '
             '{token: ..., port: ...}}}`')
    node = next(iter(data.values()), None) if isinstance(data, dict) and data else None
    params = node.get('ros__parameters') if isinstance(node, dict) else None
    if not isinstance(params, dict):
        raise PairingError(f'{path} is not a ROS parameter file: {shape}')
    bridge = params.get('bridge') or {}
    if not isinstance(bridge, dict):
        raise PairingError(f'{path}: bridge is not a mapping: {shape}')
    token, credentials = bridge.get('token') or '', str(bridge.get('credentials') or '')
    if not token and not credentials:
        raise PairingError(f'{path} sets no bridge.token: the bridge then makes a random '
                           'one per run (see its log); pass --token')
    try:
        port, tls = int(bridge.get('port', 8765)), bool(bridge.get('tls_cert'))
    except (TypeError, ValueError) as exc:
        raise PairingError(f'{path}: bridge.port is not a port number: '
                           f'{bridge.get("port")!r}') from exc
    return BridgeAddress(port, str(token), tls, credentials)


def lan_address() -> str:
    """This machine's address on the network its default route leads to; 127.0.0.1 when
    it has none."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect((TEST_NET, 9))
            address = str(probe.getsockname()[0])
        except OSError:
            return '127.0.0.1'
    return address if address != '0.0.0.0' else '127.0.0.1'
