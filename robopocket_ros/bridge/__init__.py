"""The phone bridge's ROS-free core: the protocol v1 WebSocket server and its sessions."""

from robopocket_ros.bridge.server import BridgeSettings, PhoneBridgeServer
from robopocket_ros.bridge.session import BridgeSink, PhoneSession, SessionInfo, WorldFrame

__all__ = [
    'BridgeSettings',
    'BridgeSink',
    'PhoneBridgeServer',
    'PhoneSession',
    'SessionInfo',
    'WorldFrame',
]
