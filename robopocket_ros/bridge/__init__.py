"""The phone bridge's ROS-free core: the protocol v1 WebSocket server and its sessions."""

from robopocket_ros.bridge.server import (
    BridgeSettings,
    BridgeSink,
    PhoneBridgeServer,
    SessionInfo,
    WorldFrame,
)

__all__ = ['BridgeSettings', 'BridgeSink', 'PhoneBridgeServer', 'SessionInfo', 'WorldFrame']
