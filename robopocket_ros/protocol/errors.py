"""Protocol v1 error codes (recoverable, sent in ``error``) and WebSocket close codes."""

from __future__ import annotations

from robopocket_ros.domain.errors import RobopocketError

# Recoverable errors: the bridge answers with an ``error`` message and the session lives on.
BAD_IMAGE = 'bad_image'          # frame image is not JPEG (or empty)
BAD_POSE = 'bad_pose'            # non-finite pose, quaternion not unit, position out of range
STALE_FRAME = 'stale_frame'      # frame seq not above the last one, or stamp went back
UNKNOWN_TYPE = 'unknown_type'    # a message type the server does not know
MALFORMED = 'malformed'          # not msgpack, not a map, missing/wrong field, text frame
RATE_LIMITED = 'rate_limited'    # over max_frames_per_s / max_messages_per_s: dropped
NOT_SYNCED = 'not_synced'        # a frame before the phone answered its first ping: dropped
INTERNAL = 'internal'            # a bug in the bridge (logged); the message was dropped
NOT_READY = 'not_ready'          # no dataset writer acknowledged a start: nothing is recorded

ERROR_CODES: tuple[str, ...] = (
    BAD_IMAGE, BAD_POSE, STALE_FRAME, UNKNOWN_TYPE, MALFORMED, RATE_LIMITED, NOT_SYNCED,
    INTERNAL, NOT_READY,
)

# Close codes: the bridge ends the session.
CLOSE_NORMAL = 1000
CLOSE_TOO_BIG = 1009             # a message above max_message_bytes (set by websockets)
CLOSE_BAD_TOKEN = 4001
CLOSE_BAD_HELLO = 4002           # first message not a valid hello
CLOSE_UNSUPPORTED_PROTOCOL = 4003
CLOSE_BAD_PATH = 4004            # URL path other than /v1
CLOSE_HELLO_TIMEOUT = 4008       # no hello within 5 s
CLOSE_DUPLICATE_DEVICE = 4009    # that device name has a live session
CLOSE_PING_TIMEOUT = 4010        # no pong within ping_timeout_s
CLOSE_DEVICE_NOT_ALLOWED = 4011  # the device name is not in the bridge's devices list
CLOSE_TOO_MANY_DEVICES = 4012    # max_devices names have live or recent state: try later
CLOSE_REVOKED = 4013             # the device's credential was revoked or rotated
CLOSE_TRY_AGAIN = 1013           # the bridge's connection budget is spent: try later
CLOSE_SHUTDOWN = 1001            # the bridge is stopping


MAX_REASON_CHARS = 200
"""Longest text from or about a peer that goes into an error, a close reason or a log line."""


def clip(text: str, limit: int = MAX_REASON_CHARS) -> str:
    """``text`` cut to at most ``limit`` characters, saying how long it was."""
    if len(text) <= limit:
        return text
    suffix = f'... ({len(text)} characters)'
    return text[:max(0, limit - len(suffix))] + suffix


class ProtocolError(RobopocketError):
    """A message that breaks protocol v1; ``code`` is the documented error or close code.

    The message is clipped (:func:`clip`): it may quote what a peer sent.
    """

    def __init__(self, code: str, message: str, seq: int | None = None) -> None:
        message = clip(message)
        super().__init__(f'{code}: {message}')
        self.code = code
        self.message = message
        self.seq = seq


class ClockError(ProtocolError):
    """A ping/pong sample that cannot come from honest clocks (code ``malformed``)."""

    def __init__(self, message: str) -> None:
        super().__init__(MALFORMED, message)


class JpegError(ProtocolError):
    """Image bytes that are not a well-formed JPEG (code ``bad_image``); the message says
    where."""

    def __init__(self, message: str) -> None:
        super().__init__(BAD_IMAGE, message)
