"""Reference phone client for protocol v1 (docs/phone-protocol.md): asyncio, websockets."""

from robopocket_ros.phone.client import PhoneClient, PhoneClientError, connect_retrying

__all__ = ['PhoneClient', 'PhoneClientError', 'connect_retrying']
