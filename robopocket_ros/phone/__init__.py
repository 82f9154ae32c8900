"""Reference phone client for protocol v1 (docs/phone-protocol.md): asyncio, websockets."""

from robopocket_ros.phone.client import PhoneClient, connect_retrying
from robopocket_ros.phone.errors import PhoneClientError

__all__ = ['PhoneClient', 'PhoneClientError', 'connect_retrying']
