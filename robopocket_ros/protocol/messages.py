"""Protocol v1 messages (docs/phone-protocol.md): typed values and checked msgpack codec.

Every message is one binary WebSocket frame holding one msgpack map with a string key
``type``. :func:`encode` packs a message; :func:`decode_client` / :func:`decode_server`
unpack and check every field (type, range, finiteness, unit quaternions, JPEG magic, name
patterns) and raise :class:`ProtocolError` with the documented error code. Unknown keys are
ignored (a newer phone may send more); unknown types raise ``unknown_type``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Literal, TypeAlias

import msgpack
import numpy as np

from robopocket_ros.camera import CameraModel, CameraModelError
from robopocket_ros.geometry import matrix_from_pose7, matrix_to_pose7
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.protocol.errors import (
    BAD_IMAGE,
    BAD_POSE,
    MALFORMED,
    UNKNOWN_TYPE,
    ProtocolError,
)
from robopocket_ros.wire.topics import DEVICE_NAME_PATTERN, EXTRAS_NAME_PATTERN

PROTOCOL_VERSION: Final = 1
PATH: Final = '/v1'
JPEG_MAGIC: Final = b'\xff\xd8\xff'

QUATERNION_TOLERANCE: Final = 1e-3
"""A quaternion is accepted when | ‖q‖ − 1 | ≤ this (float32 ARKit output passes easily)."""
MAX_POSITION_M: Final = 1000.0
MAX_GRIPPER_WIDTH_M: Final = 1.0
MAX_NAME_LENGTH: Final = 64
MAX_TEXT_LENGTH: Final = 256
MAX_TOKEN_LENGTH: Final = 256
MAX_EXTRAS: Final = 32
MAX_EXTRAS_LENGTH: Final = 1024
MAX_DISTORTION: Final = 8
MAX_IMAGE_SIDE: Final = 16384
MAX_STAMP_NS: Final = 2**63 - 1
MAX_LIST: Final = 4096
MAX_FEATURES: Final = 2**31 - 1

RIG_PATTERN = re.compile(r'([a-z][a-z0-9_]*)?')
"""A rig name like a device name; empty means the phone is not part of a rig."""
EPISODE_ID_PATTERN = re.compile(r'[A-Za-z0-9][A-Za-z0-9_-]{0,63}')
"""Client episode ids (a uuid fits); they become directory names, so no dots or slashes."""

TRACKING_STATES: tuple[str, ...] = (
    'normal', 'limited_initializing', 'limited_relocalizing', 'limited_excessive_motion',
    'limited_insufficient_features', 'not_available',
)
ARMS: tuple[str, ...] = ('single', 'left', 'right')
EPISODE_ACTIONS: tuple[str, ...] = ('start', 'stop', 'discard')
EPISODE_KINDS: tuple[str, ...] = ('demo', 'correction')
ACK_STATUSES: tuple[str, ...] = ('recording', 'saved', 'discarded', 'rejected')

Pose7: TypeAlias = tuple[float, float, float, float, float, float, float]


def pose_matrix(pose: Pose7) -> FloatArray:
    """The 4×4 matrix of a checked wire pose."""
    return matrix_from_pose7(pose)


# ---- client → server -------------------------------------------------------------------

@dataclass(frozen=True)
class Hello:
    """First message of a session: who the phone is and how its camera looks."""

    protocol: int
    token: str
    device: str
    camera: CameraModel
    tcp_in_camera: Pose7
    rig: str = ''
    arm: str = 'single'
    user: str = ''
    type: Literal['hello'] = 'hello'


@dataclass(frozen=True)
class Pong:
    """Answer to a ``ping``: the phone's receive and send times in its own clock."""

    id: int
    server_ns: int
    client_rx_ns: int
    client_tx_ns: int
    type: Literal['pong'] = 'pong'


@dataclass(frozen=True)
class Frame:
    """One tracked camera frame: pose, tracking state, gripper, optional JPEG and extras."""

    seq: int
    stamp_ns: int
    camera_pose: Pose7
    tracking: str
    features: int
    gripper_width: float
    image: bytes | None = None
    extras: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    type: Literal['frame'] = 'frame'


@dataclass(frozen=True)
class Episode:
    """Start, stop or discard a recording; ``stamp_ns`` (optional) is the press time."""

    action: str
    episode: str
    kind: str = 'demo'
    task: str = ''
    scene: str = ''
    stamp_ns: int | None = None
    type: Literal['episode'] = 'episode'


@dataclass(frozen=True)
class Intervene:
    """The physical button: ask for a new foresight now."""

    stamp_ns: int
    type: Literal['intervene'] = 'intervene'


@dataclass(frozen=True)
class RobotBase:
    """Where the user placed the virtual robot's base, in ARKit world."""

    pose: Pose7
    stamp_ns: int | None = None
    type: Literal['robot_base'] = 'robot_base'


ClientMessage: TypeAlias = Hello | Pong | Frame | Episode | Intervene | RobotBase


# ---- server → client -------------------------------------------------------------------

@dataclass(frozen=True)
class Welcome:
    """The server accepted the hello."""

    session: str
    server_time_ns: int
    pred_horizon: int
    exec_horizon: int
    action_dt: float
    model_version: str | None
    protocol: int = PROTOCOL_VERSION
    type: Literal['welcome'] = 'welcome'


@dataclass(frozen=True)
class Ping:
    """Clock probe: the phone answers with a ``pong`` at once."""

    id: int
    server_ns: int
    type: Literal['ping'] = 'ping'


@dataclass(frozen=True)
class Foresight:
    """A predicted TCP path, in ARKit world, ready to draw."""

    query: int
    frame_seq: int
    model_version: str | None
    poses: tuple[Pose7, ...]
    gripper: tuple[float, ...]
    dt: float
    exec_horizon: int
    server_latency_ms: float
    type: Literal['foresight'] = 'foresight'


@dataclass(frozen=True)
class Feedback:
    """The validator's verdict on one frame."""

    seq: int
    valid: bool
    reasons: tuple[str, ...] = ()
    joints: tuple[float, ...] | None = None
    type: Literal['feedback'] = 'feedback'


@dataclass(frozen=True)
class EpisodeAck:
    """The dataset writer's answer to an episode action."""

    episode: str
    action: str
    status: str
    frames: int = 0
    invalid_frames: int = 0
    reason: str = ''
    type: Literal['episode_ack'] = 'episode_ack'


@dataclass(frozen=True)
class Replay:
    """A recorded trajectory (ARKit world) for AR trajectory replay, after a save."""

    episode: str
    poses: tuple[Pose7, ...]
    gripper: tuple[float, ...]
    valid: tuple[bool, ...]
    dt: float
    type: Literal['replay'] = 'replay'


@dataclass(frozen=True)
class Model:
    """The inference server switched models (None: no model loaded)."""

    version: str | None
    type: Literal['model'] = 'model'


@dataclass(frozen=True)
class Error:
    """A recoverable error: the offending message was dropped, the session lives on."""

    code: str
    message: str
    seq: int | None = None
    type: Literal['error'] = 'error'


ServerMessage: TypeAlias = (Welcome | Ping | Foresight | Feedback | EpisodeAck | Replay | Model
                            | Error)
Message: TypeAlias = ClientMessage | ServerMessage


# ---- encoding ----------------------------------------------------------------------------

def to_wire(message: Message) -> dict[str, Any]:
    """The msgpack-ready map of a message (tuples become lists, None fields stay null)."""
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
            value = [list(v) if isinstance(v, tuple) else v for v in value]
        out[name] = value
    if isinstance(message, Frame) and message.image is None:
        del out['image']
    for optional in ('stamp_ns', 'seq'):
        if optional in out and out[optional] is None and not isinstance(message, Frame):
            del out[optional]
    return out


def encode(message: Message) -> bytes:
    """One binary WebSocket frame's worth of msgpack."""
    return bytes(msgpack.packb(to_wire(message), use_bin_type=True))


# ---- decoding ----------------------------------------------------------------------------

def unpack(data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """The msgpack map in ``data`` with its string ``type``; raises ``malformed`` otherwise."""
    try:
        raw = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=True)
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
    parser = _CLIENT_PARSERS.get(raw['type'])
    if parser is None:
        raise ProtocolError(UNKNOWN_TYPE, f"unknown client message type {raw['type']!r}; "
                            f'known: {sorted(_CLIENT_PARSERS)}')
    message: ClientMessage = parser(_Fields(raw))
    return message


def decode_server(data: bytes | bytearray | memoryview) -> ServerMessage:
    """Decode and check one server → client message (the reference client uses it)."""
    return parse_server(unpack(data))


def parse_server(raw: dict[str, Any]) -> ServerMessage:
    """Check one unpacked server → client message."""
    parser = _SERVER_PARSERS.get(raw['type'])
    if parser is None:
        raise ProtocolError(UNKNOWN_TYPE, f"unknown server message type {raw['type']!r}")
    message: ServerMessage = parser(_Fields(raw))
    return message


def _kind(value: object) -> str:
    return 'nil' if value is None else type(value).__name__


class _Fields:
    """Typed access to the fields of one raw message, raising ProtocolError on misuse."""

    _MISSING: Final = object()

    def __init__(self, raw: dict[str, Any]) -> None:
        self.raw = raw
        self.type = str(raw['type'])
        seq = raw.get('seq')
        self.seq = seq if isinstance(seq, int) and not isinstance(seq, bool) else None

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

    def flag(self, key: str) -> bool:
        value = self.get(key)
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
        return self.text(key, max_length=max_length)  # type: ignore[no-any-return]

    def choice(self, key: str, options: Sequence[str], default: Any = _MISSING) -> str:
        value = self.get(key, default)
        if not isinstance(value, str) or value not in options:
            raise self.fail(key, f'{value!r} is not one of {list(options)}')
        return value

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
            model=cam.choice('model', ('fisheye', 'pinhole')),  # type: ignore[arg-type]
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
    return Episode(
        action=f.choice('action', EPISODE_ACTIONS),
        episode=f.text('episode', EPISODE_ID_PATTERN, MAX_NAME_LENGTH),
        kind=f.choice('kind', EPISODE_KINDS, default='demo'),
        task=f.text('task', default=''),
        scene=f.text('scene', default=''),
        stamp_ns=f.integer('stamp_ns', default=None),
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
    return Foresight(
        query=f.integer('query'), frame_seq=f.integer('frame_seq', -1),
        model_version=f.optional_str('model_version'), poses=f.poses('poses'),
        gripper=f.floats('gripper', 0.0, 10.0),
        dt=f.real('dt', 1e-6, 60.0), exec_horizon=f.integer('exec_horizon', 0, 4096),
        server_latency_ms=f.real('server_latency_ms', 0.0, 1e9),
    )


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
        action=f.choice('action', (*EPISODE_ACTIONS, 'abort')),
        status=f.choice('status', ACK_STATUSES), frames=f.integer('frames', default=0),
        invalid_frames=f.integer('invalid_frames', default=0), reason=f.text('reason', default=''),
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


def poses_to_wire(matrices: FloatArray) -> tuple[Pose7, ...]:
    """(N, 4, 4) poses as wire poses (helper for the bridge's foresight and replay)."""
    flat = np.asarray(matrix_to_pose7(matrices), dtype=np.float64).reshape(-1, 7)
    return tuple(tuple(float(v) for v in row) for row in flat)  # type: ignore[misc]
