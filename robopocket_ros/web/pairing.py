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
    tls: bool


def bridge_address_from_params(path: Path) -> BridgeAddress:
    """Port, token and TLS of a phone_bridge ROS parameter file (``bridge.port``,
    ``bridge.token``, ``bridge.tls_cert``; the file's first node entry)."""
    try:
        data: Any = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise PairingError(f'cannot read the parameter file {path}: {exc}') from exc
    try:
        node = next(iter(data.values()))
        bridge = node['ros__parameters']['bridge']
        port, token = int(bridge.get('port', 8765)), str(bridge['token'])
        tls = bool(bridge.get('tls_cert'))
    except (AttributeError, KeyError, StopIteration, TypeError, ValueError) as exc:
        raise PairingError(f'{path} is not a phone_bridge parameter file with '
                           f'bridge.token: {exc!r}') from exc
    if not token:
        raise PairingError(f'{path} sets no bridge.token: the bridge then makes a random '
                           'one per run (see its log); pass --token')
    return BridgeAddress(port, token, tls)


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
