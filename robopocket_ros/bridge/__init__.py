"""The phone bridge's ROS-free core: the protocol v1 WebSocket server and its sessions."""

from robopocket_ros.bridge.errors import BridgeError, RelayError
from robopocket_ros.bridge.server import BridgeSettings, PhoneBridgeServer
from robopocket_ros.bridge.session import (
    BridgeSink,
    PhoneSession,
    SessionInfo,
    SessionStats,
    WorldFrame,
)

__all__ = [
    'BridgeError',
    'BridgeSettings',
    'BridgeSink',
    'PhoneBridgeServer',
    'PhoneSession',
    'RelayError',
    'SessionInfo',
    'SessionStats',
    'WorldFrame',
]
