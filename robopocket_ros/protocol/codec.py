"""Protocol v1 codec (docs/phone-protocol.md): msgpack packing and checked unpacking.

Every message is one binary WebSocket frame holding one msgpack map with a string key
``type``. :func:`encode` packs a message; :func:`decode_client` / :func:`decode_server`
unpack and check every field (type, range, finiteness, unit quaternions, JPEG magic, name
patterns) and raise :class:`ProtocolError` with the documented error code. Unknown keys are
ignored (a newer peer may send more), so an optional key added later, packed only when it
has a value, leaves every older receiver working; unknown types raise ``unknown_type``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final, TypeVar, get_args

import msgpack

from robopocket_ros.domain.camera import CameraKind, CameraModel
from robopocket_ros.domain.errors import CameraModelError, EventError
from robopocket_ros.domain.events import (
    ACTIONS,
    ARMS,
    KINDS,
    PHONE_ACTIONS,
    check_outcome,
    check_tags,
)
from robopocket_ros.protocol.errors import (
    BAD_IMAGE,
    BAD_POSE,
    MALFORMED,
    UNKNOWN_TYPE,
    JpegError,
    ProtocolError,
)
from robopocket_ros.protocol.jpeg import jpeg_size
from robopocket_ros.protocol.messages import (
    ACK_STATUSES,
    EPISODE_ID_PATTERN,
    JPEG_MAGIC,
    MAX_DISTORTION,
    MAX_EXTRAS,
    MAX_EXTRAS_LENGTH,
    MAX_FEATURES,
    MAX_FORESIGHT_SAMPLES,
    MAX_GRIPPER_WIDTH_M,
    MAX_IMAGE_SIDE,
    MAX_LIST,
    MAX_NAME_LENGTH,
    MAX_POSITION_M,
    MAX_STAMP_NS,
    MAX_TEXT_LENGTH,
    MAX_TOKEN_LENGTH,
    QUATERNION_TOLERANCE,
    RIG_PATTERN,
    ClientMessage,
    Episode,
    EpisodeAck,
    Error,
    Feedback,
    Foresight,
    Frame,
    Hello,
    Intervene,
    Message,
    Model,
    Ping,
    Pong,
    Pose7,
    Replay,
    RobotBase,
    ServerMessage,
    Welcome,
)
from robopocket_ros.wire.topics import DEVICE_NAME_PATTERN, EXTRAS_NAME_PATTERN, TRACKING_STATES

CAMERA_KINDS: tuple[CameraKind, ...] = get_args(CameraKind)
_Choice = TypeVar('_Choice', bound=str)


_ABSENT_WHEN_NONE: Final = ('stamp_ns', 'seq', 'outcome', 'spread', 'gripper_disagreement',
                             'samples', 'device')
"""Optional keys left out of a message while None (a frame keeps all of its keys)."""


def _lists(value: Any) -> Any:
    return [_lists(v) for v in value] if isinstance(value, tuple) else value


def to_wire(message: Message) -> dict[str, Any]:
    """The msgpack-ready map of a message (tuples become lists, None fields stay null
    unless their key is optional; a hello that wants no samples does not say so)."""
    out: dict[str, Any] = {}
    for name in message.__dataclass_fields__:
        value = getattr(message, name)
        if isinstance(value, CameraModel):
            value = {'model': value.model, 'width': value.width, 'height': value.height,
                     'fx': value.fx, 'fy': value.fy, 'cx': value.cx, 'cy': value.cy,
                     'distortion': list(value.distortion)}
        elif isinstance(value, Mapping):
            value = {k: list(v) for k, v in value.items()}
        elif isinstance(value, tuple):
            value = _lists(value)
        out[name] = value
    if isinstance(message, Frame) and message.image is None:
        del out['image']
    if isinstance(message, Episode) and not message.tags:
        del out['tags']
    if isinstance(message, Hello) and not message.want_samples:
        del out['want_samples']
    for optional in _ABSENT_WHEN_NONE:
        if optional in out and out[optional] is None and not isinstance(message, Frame):
            del out[optional]
    return out


def encode(message: Message) -> bytes:
    """One binary WebSocket frame's worth of msgpack."""
    return bytes(msgpack.packb(to_wire(message), use_bin_type=True))


# ---- decoding ----------------------------------------------------------------------------

@dataclass(frozen=True)
class UnpackLimits:
    """The largest strings, byte strings, arrays and maps one message may declare: msgpack
    checks each declared size against them before it allocates anything."""

    max_str_len: int
    max_bin_len: int
    max_array_len: int
    max_map_len: int


PRE_AUTH_LIMITS = UnpackLimits(max_str_len=1024, max_bin_len=1024, max_array_len=64,
                               max_map_len=32)
"""A hello, before its token is checked: small fields only (its largest array is the
camera's distortion, its largest map the hello itself)."""
SESSION_LIMITS = UnpackLimits(max_str_len=4 * MAX_TEXT_LENGTH, max_bin_len=2**31 - 1,
                              max_array_len=MAX_EXTRAS_LENGTH, max_map_len=2 * MAX_EXTRAS)
"""Client messages of an authenticated session (a JPEG is bounded by the message size)."""
SERVER_LIMITS = UnpackLimits(max_str_len=64 * MAX_TEXT_LENGTH, max_bin_len=2**31 - 1,
                             max_array_len=MAX_LIST, max_map_len=2 * MAX_EXTRAS)
"""Server messages, as a client reads them (a replay holds up to MAX_LIST poses)."""


def _str_keyed(pairs: list[tuple[Any, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if not isinstance(key, str):
            raise ProtocolError(MALFORMED, f'map keys must be strings, got {_kind(key)}')
        out[key] = value
    return out


def unpack(data: bytes | bytearray | memoryview, limits: UnpackLimits = SESSION_LIMITS
           ) -> dict[str, Any]:
    """The msgpack map in ``data`` with its string ``type``; raises ``malformed`` otherwise
    (also for a map key that is not a string, or a size over ``limits``)."""
    try:
        raw = msgpack.unpackb(bytes(data), raw=False, use_list=True,
                              object_pairs_hook=_str_keyed,
                              max_str_len=limits.max_str_len, max_bin_len=limits.max_bin_len,
                              max_array_len=limits.max_array_len,
                              max_map_len=limits.max_map_len, max_ext_len=0)
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack raises many kinds (ExtraData, ValueError, ...)
        raise ProtocolError(MALFORMED, f'not a msgpack message: {type(exc).__name__}: {exc}'
                            ) from exc
    if not isinstance(raw, dict):
        raise ProtocolError(MALFORMED, f'message must be a msgpack map, got {_kind(raw)}')
    kind = raw.get('type')
    if not isinstance(kind, str):
        raise ProtocolError(MALFORMED, "message map lacks a string 'type'")
    return raw


def decode_client(data: bytes | bytearray | memoryview) -> ClientMessage:
    """Decode and check one client → server message."""
    return parse_client(unpack(data))


def parse_client(raw: dict[str, Any]) -> ClientMessage:
    """Check one unpacked client → server message (see :func:`unpack`)."""
    message: ClientMessage = _parse(raw, _CLIENT_PARSERS, 'client')
    return message


def decode_server(data: bytes | bytearray | memoryview) -> ServerMessage:
    """Decode and check one server → client message (the reference client uses it)."""
    return parse_server(unpack(data, SERVER_LIMITS))


def parse_server(raw: dict[str, Any]) -> ServerMessage:
    """Check one unpacked server → client message."""
    message: ServerMessage = _parse(raw, _SERVER_PARSERS, 'server')
    return message


def _parse(raw: dict[str, Any], parsers: Mapping[str, Any], side: str) -> Any:
    parser = parsers.get(raw['type'])
    if parser is None:
        raise ProtocolError(UNKNOWN_TYPE, f"unknown {side} message type {raw['type']!r}; "
                            f'known: {sorted(parsers)}')
    return parser(_Fields(raw))


def _kind(value: object) -> str:
    return 'nil' if value is None else type(value).__name__


class _Fields:
    """Typed access to the fields of one raw message, raising ProtocolError on misuse."""

    _MISSING: Final = object()

    def __init__(self, raw: dict[str, Any]) -> None:
        self.raw = raw
        self.type = str(raw['type'])
        seq = raw.get('seq')
        valid_seq = isinstance(seq, int) and not isinstance(seq, bool) and 0 <= seq <= MAX_STAMP_NS
        self.seq = seq if valid_seq else None   # an error echoes only a seq that can be one

    def fail(self, key: str, what: str, code: str = MALFORMED) -> ProtocolError:
        return ProtocolError(code, f'{self.type}.{key}: {what}', self.seq)

    def get(self, key: str, default: Any = _MISSING) -> Any:
        if key not in self.raw or (self.raw[key] is None and default is not self._MISSING):
            if default is self._MISSING:
                raise self.fail(key, 'missing')
            return default
        return self.raw[key]

    def integer(self, key: str, lo: int = 0, hi: int = MAX_STAMP_NS, default: Any = _MISSING,
            ) -> Any:
        value = self.get(key, default)
        if value is default and default is not self._MISSING:
            return value
        if not isinstance(value, int) or isinstance(value, bool):
            raise self.fail(key, f'must be an integer, got {_kind(value)}')
        if not lo <= value <= hi:
            raise self.fail(key, f'{value} is outside [{lo}, {hi}]')
        return value

    def real(self, key: str, lo: float, hi: float, default: Any = _MISSING,
              code: str = MALFORMED) -> Any:
        value = self.get(key, default)
        if value is default and default is not self._MISSING:
            return value
        return self.number(key, value, lo, hi, code)

    def number(self, key: str, value: Any, lo: float, hi: float, code: str = MALFORMED,
               ) -> float:
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise self.fail(key, f'must be a number, got {_kind(value)}', code)
        number = float(value)
        if not math.isfinite(number):
            raise self.fail(key, f'must be finite, got {number}', code)
        if not lo <= number <= hi:
            raise self.fail(key, f'{number} is outside [{lo}, {hi}]', code)
        return number

    def flag(self, key: str, default: Any = _MISSING) -> bool:
        value = self.get(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f'must be true or false, got {_kind(value)}')
        return value

    def text(self, key: str, pattern: re.Pattern[str] | None = None,
            max_length: int = MAX_TEXT_LENGTH, default: Any = _MISSING) -> Any:
        value = self.get(key, default)
        if value is default and default is not self._MISSING:
            return value
        if not isinstance(value, str):
            raise self.fail(key, f'must be a string, got {_kind(value)}')
        if len(value) > max_length:
            raise self.fail(key, f'longer than {max_length} characters')
        if pattern is not None and not pattern.fullmatch(value):
            raise self.fail(key, f'{value!r} must match {pattern.pattern}')
        return value

    def optional_str(self, key: str, max_length: int = MAX_TEXT_LENGTH) -> str | None:
        value = self.raw.get(key)
        if value is None:
            return None
        text: str = self.text(key, max_length=max_length)
        return text

    def choice(self, key: str, options: tuple[_Choice, ...], default: Any = _MISSING,
               ) -> _Choice:
        value = self.get(key, default)
        for option in options:
            if isinstance(value, str) and value == option:
                return option
        raise self.fail(key, f'{value!r} is not one of {list(options)}')

    def items(self, key: str, max_length: int = MAX_LIST, value: Any = _MISSING,
             code: str = MALFORMED) -> list[Any]:
        if value is self._MISSING:
            value = self.get(key)
        if not isinstance(value, list):
            raise self.fail(key, f'must be a list, got {_kind(value)}', code)
        if len(value) > max_length:
            raise self.fail(key, f'has {len(value)} items, at most {max_length} allowed', code)
        return value

    def floats(self, key: str, lo: float = -math.inf, hi: float = math.inf,
               max_length: int = MAX_LIST, value: Any = _MISSING) -> tuple[float, ...]:
        items = self.items(key, max_length, value)
        return tuple(self.number(key, v, max(lo, -1e300), min(hi, 1e300)) for v in items)

    def pose(self, key: str, value: Any = _MISSING) -> Pose7:
        if value is self._MISSING:
            value = self.get(key)
        items = self.items(key, 7, value, code=BAD_POSE)
        if len(items) != 7:
            raise self.fail(key, f'pose must be [x, y, z, qx, qy, qz, qw], got {len(items)} '
                            'numbers', BAD_POSE)
        xyz = [self.number(key, v, -MAX_POSITION_M, MAX_POSITION_M, BAD_POSE) for v in items[:3]]
        quat = [self.number(key, v, -2.0, 2.0, BAD_POSE) for v in items[3:]]
        norm = math.sqrt(math.fsum(q * q for q in quat))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise self.fail(key, f'quaternion norm {norm:.6f} is not 1 (±{QUATERNION_TOLERANCE})',
                            BAD_POSE)
        return (xyz[0], xyz[1], xyz[2], quat[0], quat[1], quat[2], quat[3])

    def poses(self, key: str) -> tuple[Pose7, ...]:
        return tuple(self.pose(key, p) for p in self.items(key))


def _camera(f: _Fields) -> CameraModel:
    raw = f.get('camera')
    if not isinstance(raw, dict):
        raise f.fail('camera', f'must be a map, got {_kind(raw)}')
    cam = _Fields({'type': 'hello.camera', **raw})
    try:
        return CameraModel(
            model=cam.choice('model', CAMERA_KINDS),
            width=cam.integer('width', 1, MAX_IMAGE_SIDE),
            height=cam.integer('height', 1, MAX_IMAGE_SIDE),
            fx=cam.real('fx', 1e-3, 1e6), fy=cam.real('fy', 1e-3, 1e6),
            cx=cam.real('cx', -1e6, 1e6), cy=cam.real('cy', -1e6, 1e6),
            distortion=cam.floats('distortion', -1e6, 1e6, MAX_DISTORTION),
        )
    except CameraModelError as exc:
        raise f.fail('camera', str(exc)) from exc


def _hello(f: _Fields) -> Hello:
    return Hello(
        protocol=f.integer('protocol', 0, 2**31),
        token=f.text('token', max_length=MAX_TOKEN_LENGTH),
        device=f.text('device', DEVICE_NAME_PATTERN, MAX_NAME_LENGTH),
        camera=_camera(f),
        tcp_in_camera=f.pose('tcp_in_camera'),
        rig=f.text('rig', RIG_PATTERN, MAX_NAME_LENGTH, default=''),
        arm=f.choice('arm', ARMS, default='single'),
        user=f.text('user', max_length=MAX_NAME_LENGTH, default=''),
        want_samples=f.flag('want_samples', default=False),
    )


def _pong(f: _Fields) -> Pong:
    return Pong(id=f.integer('id'), server_ns=f.integer('server_ns'),
                client_rx_ns=f.integer('client_rx_ns'), client_tx_ns=f.integer('client_tx_ns'))


def _extras(f: _Fields) -> dict[str, tuple[float, ...]]:
    raw = f.get('extras', {})
    if not isinstance(raw, dict):
        raise f.fail('extras', f'must be a map of name → list of floats, got {_kind(raw)}')
    if len(raw) > MAX_EXTRAS:
        raise f.fail('extras', f'has {len(raw)} names, at most {MAX_EXTRAS} allowed')
    out: dict[str, tuple[float, ...]] = {}
    for name, values in raw.items():
        if len(name) > MAX_NAME_LENGTH or not EXTRAS_NAME_PATTERN.fullmatch(name):
            raise f.fail('extras', f'name {name!r} must match {EXTRAS_NAME_PATTERN.pattern}')
        out[name] = f.floats(f'extras.{name}', -3.4e38, 3.4e38, MAX_EXTRAS_LENGTH, values)
    return out


def _frame(f: _Fields) -> Frame:
    image = f.raw.get('image')
    if image is not None:
        if not isinstance(image, bytes):
            raise f.fail('image', f'must be binary (msgpack bin), got {_kind(image)}', BAD_IMAGE)
        if image[:3] != JPEG_MAGIC:
            raise f.fail('image', f'is not JPEG (starts {image[:4].hex()}, expected ffd8ff)',
                         BAD_IMAGE)
        try:
            jpeg_size(image, MAX_IMAGE_SIDE)
        except JpegError as exc:
            raise f.fail('image', f'is not a well-formed JPEG: {exc.message}', BAD_IMAGE) \
                from None
    return Frame(
        seq=f.integer('seq'),
        stamp_ns=f.integer('stamp_ns'),
        camera_pose=f.pose('camera_pose'),
        tracking=f.choice('tracking', TRACKING_STATES),
        features=f.integer('features', 0, MAX_FEATURES),
        gripper_width=f.real('gripper_width', 0.0, MAX_GRIPPER_WIDTH_M),
        image=image,
        extras=_extras(f),
    )


def _episode(f: _Fields) -> Episode:
    action = f.choice('action', PHONE_ACTIONS)
    for key in ('outcome', 'tags'):
        if f.raw.get(key) not in (None, []) and action != 'stop':
            raise f.fail(key, f'only a stop may carry it, not a {action}')
    try:
        outcome = check_outcome(f.raw.get('outcome'))
    except EventError as exc:
        raise f.fail('outcome', str(exc)) from None
    try:
        tags = check_tags(f.get('tags', ()))
    except EventError as exc:
        raise f.fail('tags', str(exc)) from None
    return Episode(
        action=action,
        episode=f.text('episode', EPISODE_ID_PATTERN, MAX_NAME_LENGTH),
        kind=f.choice('kind', KINDS, default='demo'),
        task=f.text('task', default=''),
        scene=f.text('scene', default=''),
        stamp_ns=f.integer('stamp_ns', default=None),
        outcome=outcome,
        tags=tags,
    )


def _intervene(f: _Fields) -> Intervene:
    return Intervene(stamp_ns=f.integer('stamp_ns'))


def _robot_base(f: _Fields) -> RobotBase:
    return RobotBase(pose=f.pose('pose'), stamp_ns=f.integer('stamp_ns', default=None))


def _welcome(f: _Fields) -> Welcome:
    return Welcome(
        protocol=f.integer('protocol', 0, 2**31), session=f.text('session'),
        server_time_ns=f.integer('server_time_ns'),
        pred_horizon=f.integer('pred_horizon', 1, 4096),
        exec_horizon=f.integer('exec_horizon', 1, 4096),
        action_dt=f.real('action_dt', 1e-6, 60.0),
        model_version=f.optional_str('model_version'),
    )


def _ping(f: _Fields) -> Ping:
    return Ping(id=f.integer('id'), server_ns=f.integer('server_ns'))


def _foresight(f: _Fields) -> Foresight:
    poses = f.poses('poses')
    return Foresight(
        query=f.integer('query'), frame_seq=f.integer('frame_seq', -1),
        model_version=f.optional_str('model_version'), poses=poses,
        gripper=f.floats('gripper', 0.0, 10.0),
        dt=f.real('dt', 1e-6, 60.0), exec_horizon=f.integer('exec_horizon', 0, 4096),
        server_latency_ms=f.real('server_latency_ms', 0.0, 1e9),
        spread=_per_waypoint(f, 'spread', len(poses), MAX_POSITION_M),
        gripper_disagreement=_per_waypoint(f, 'gripper_disagreement', len(poses), 1.0),
        samples=_samples(f, len(poses)),
    )


def _per_waypoint(f: _Fields, key: str, waypoints: int, hi: float) -> tuple[float, ...] | None:
    """An optional list of one number in [0, hi] per waypoint."""
    value = f.raw.get(key)
    if value is None:
        return None
    values = f.floats(key, 0.0, hi, value=value)
    if len(values) != waypoints:
        raise f.fail(key, f'has {len(values)} values for {waypoints} poses: one per waypoint')
    return values


def _samples(f: _Fields, waypoints: int) -> tuple[tuple[Pose7, ...], ...] | None:
    """The optional sampled plans: at most MAX_FORESIGHT_SAMPLES, each of ``waypoints`` poses."""
    value = f.raw.get('samples')
    if value is None:
        return None
    plans = []
    for i, plan in enumerate(f.items('samples', MAX_FORESIGHT_SAMPLES, value)):
        poses = f.items('samples', value=plan)
        if len(poses) != waypoints:
            raise f.fail('samples', f'plan {i} has {len(poses)} poses, the foresight '
                         f'{waypoints}')
        plans.append(tuple(f.pose('samples', p) for p in poses))
    return tuple(plans)


def _feedback(f: _Fields) -> Feedback:
    joints = f.raw.get('joints')
    return Feedback(
        seq=f.integer('seq'), valid=f.flag('valid'),
        reasons=tuple(_text(f, 'reasons', r) for r in f.items('reasons')),
        joints=None if joints is None else f.floats('joints', value=joints),
    )


def _text(f: _Fields, key: str, value: Any) -> str:
    if not isinstance(value, str) or len(value) > MAX_TEXT_LENGTH:
        raise f.fail(key, f'items must be strings of at most {MAX_TEXT_LENGTH} characters')
    return value


def _episode_ack(f: _Fields) -> EpisodeAck:
    return EpisodeAck(
        episode=f.text('episode', max_length=MAX_NAME_LENGTH),
        action=f.choice('action', ACTIONS),
        status=f.choice('status', ACK_STATUSES), frames=f.integer('frames', default=0),
        invalid_frames=f.integer('invalid_frames', default=0), reason=f.text('reason', default=''),
        device=f.optional_str('device', MAX_NAME_LENGTH),
    )


def _replay(f: _Fields) -> Replay:
    valid = f.items('valid')
    if not all(isinstance(v, bool) for v in valid):
        raise f.fail('valid', 'items must be true or false')
    return Replay(
        episode=f.text('episode', max_length=MAX_NAME_LENGTH),
        poses=f.poses('poses'), gripper=f.floats('gripper', 0.0, 10.0),
        valid=tuple(valid), dt=f.real('dt', 1e-6, 60.0),
    )


def _model(f: _Fields) -> Model:
    return Model(version=f.optional_str('version'))


def _error(f: _Fields) -> Error:
    return Error(code=f.text('code', max_length=MAX_NAME_LENGTH),
                 message=f.text('message', max_length=4096), seq=f.integer('seq', default=None))


_CLIENT_PARSERS: dict[str, Any] = {
    'hello': _hello, 'pong': _pong, 'frame': _frame, 'episode': _episode,
    'intervene': _intervene, 'robot_base': _robot_base,
}
_SERVER_PARSERS: dict[str, Any] = {
    'welcome': _welcome, 'ping': _ping, 'foresight': _foresight, 'feedback': _feedback,
    'episode_ack': _episode_ack, 'replay': _replay, 'model': _model, 'error': _error,
}
