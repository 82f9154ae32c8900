"""Protocol v1 server: sessions, authentication, limits, clock mapping, frame conversion.

The server runs an asyncio loop in its own thread. What the phones send comes out, checked
and converted into server time and ROS world, through a :class:`BridgeSink` (the ROS node
implements it with publishers). What goes back to the phones is handed in from any thread
with :meth:`PhoneBridgeServer.send` / :meth:`PhoneBridgeServer.broadcast`.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import secrets
import ssl
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Protocol

import websockets
from websockets.asyncio.server import Server, ServerConnection, serve

from robopocket_ros.bridge.poses import tcp_from_arkit_camera7
from robopocket_ros.camera import CameraModel
from robopocket_ros.events import EpisodeEvent
from robopocket_ros.geometry import arkit_to_world
from robopocket_ros.geometry.poses import FloatArray
from robopocket_ros.protocol import (
    PATH,
    PROTOCOL_VERSION,
    ClockError,
    ClockEstimator,
    ClockSample,
    Episode,
    Error,
    Frame,
    FrameOrder,
    Hello,
    Intervene,
    Ping,
    Pong,
    Pose7,
    ProtocolError,
    RobotBase,
    ServerMessage,
    TokenBucket,
    Welcome,
    encode,
    parse_client,
    pose_matrix,
    unpack,
)
from robopocket_ros.protocol import errors as codes

LOG = logging.getLogger(__name__)

HELLO_TIMEOUT_S = 5.0
SYNC_BURST_S = 2.0
"""For this long after the welcome the server pings every SYNC_BURST_INTERVAL_S."""
SYNC_BURST_INTERVAL_S = 0.02
MAX_PAST_S = 60.0
"""A frame stamp that maps further than this into the past is refused (stale_frame)."""
MAX_FUTURE_S = 5.0
"""A frame stamp that maps further than this into the future is refused (stale_frame)."""
OUTBOX_DEPTH = 256
MAX_EXTRAS_NAMES = 32
"""Distinct extras names one device may publish (each one is a topic)."""
ERROR_REPLIES_PER_S = 20.0
BAD_TOKEN_DELAY_S = 0.5
"""A bad token is answered (4001) only after this long, to slow down guessing."""


@dataclass(frozen=True)
class BridgeSettings:
    """Everything the server needs to know (the node fills it from ROS parameters)."""

    token: str
    host: str = '127.0.0.1'
    port: int = 8765
    max_message_bytes: int = 8 * 1024 * 1024
    tls_cert: str = ''
    tls_key: str = ''
    ping_interval_s: float = 0.1
    ping_timeout_s: float = 3.0
    max_frames_per_s: float = 120.0
    max_messages_per_s: float = 400.0
    feedback_rate_hz: float = 10.0
    pred_horizon: int = 16
    exec_horizon: int = 8
    action_dt: float = 0.1
    hello_timeout_s: float = HELLO_TIMEOUT_S

    def __post_init__(self) -> None:
        if not self.token:
            raise ValueError('the bridge needs a token: there is no unauthenticated mode')
        if bool(self.tls_cert) != bool(self.tls_key):
            raise ValueError('tls_cert and tls_key go together: set both or neither')


@dataclass(frozen=True)
class SessionInfo:
    """One phone's session, as its hello described it."""

    device: str
    session: str
    camera: CameraModel
    tcp_in_camera: Pose7           # TCP in the ARKit camera frame
    rig: str
    arm: str
    user: str
    connected_ns: int


@dataclass(frozen=True)
class WorldFrame:
    """A checked frame in server time and ROS world, ready to publish."""

    seq: int
    stamp_ns: int                  # capture time, server clock
    received_ns: int               # when the bridge received it, server clock
    tcp_pose: Pose7                # <device>/tcp in world
    camera_pose: Pose7             # ARKit camera pose in ARKit world (as sent)
    tracking: str
    features: int
    gripper_width: float
    image: bytes | None
    extras: dict[str, tuple[float, ...]]


class BridgeSink(Protocol):
    """Where the server's checked input goes (called in the server's thread)."""

    def session_started(self, info: SessionInfo) -> None:
        """A phone passed its hello (create its publishers, latch its CameraInfo)."""

    def frame(self, info: SessionInfo, frame: WorldFrame) -> None:
        """One frame of a session."""

    def episode(self, info: SessionInfo, event: EpisodeEvent) -> None:
        """An episode transition (also ``abort`` when a phone drops mid-episode)."""

    def intervene(self, info: SessionInfo, stamp_ns: int) -> None:
        """The physical button, at a server-time stamp."""

    def robot_base(self, info: SessionInfo, pose_world: FloatArray, stamp_ns: int) -> None:
        """The virtual robot's base pose in world."""

    def session_ended(self, info: SessionInfo, reason: str) -> None:
        """The session is gone."""


@dataclass
class _Session:
    info: SessionInfo
    ws: ServerConnection
    loop: asyncio.AbstractEventLoop
    outbox: asyncio.Queue[bytes]
    frames: TokenBucket
    messages: TokenBucket
    error_replies: TokenBucket
    clock: ClockEstimator = field(default_factory=ClockEstimator)
    order: FrameOrder = field(default_factory=FrameOrder)
    pings: OrderedDict[int, int] = field(default_factory=OrderedDict)
    next_ping: int = 1
    last_pong_ns: int = 0
    active_episode: Episode | None = None
    extras_names: set[str] = field(default_factory=set)
    dropped_out: int = 0

    def enqueue(self, data: bytes) -> None:
        """Queue bytes for the phone; drops the oldest when the phone does not keep up."""
        if self.outbox.full():
            self.outbox.get_nowait()
            self.dropped_out += 1
        self.outbox.put_nowait(data)


class PhoneBridgeServer:
    """The protocol v1 WebSocket server in its own thread; one session per device name."""

    def __init__(self, settings: BridgeSettings, sink: BridgeSink,
                 log: logging.Logger | None = None) -> None:
        self.settings = settings
        self._sink = sink
        self._log = log or LOG
        self._token = settings.token.encode()
        self._sessions: dict[str, _Session] = {}
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: Server | None = None
        self._thread: threading.Thread | None = None
        self._started = threading.Event()
        self._stop: asyncio.Event | None = None
        self._start_error: BaseException | None = None
        self.model_version: str | None = None
        self.port = settings.port
        self.internal_errors = 0
        """Exceptions that are bugs in the bridge (each one logged with its traceback)."""

    # ---- lifecycle ---------------------------------------------------------------------

    def start(self, timeout: float = 10.0) -> None:
        """Start listening in a background thread; raises if the port cannot be bound."""
        self._thread = threading.Thread(target=self._run, name='phone-bridge', daemon=True)
        self._thread.start()
        if not self._started.wait(timeout):
            raise RuntimeError('phone bridge server did not start in time')
        if self._start_error is not None:
            raise RuntimeError(f'phone bridge cannot listen on {self.settings.host}:'
                               f'{self.settings.port}: {self._start_error}'
                               ) from self._start_error

    def stop(self, timeout: float = 5.0) -> None:
        """Close every session (1001) and stop the thread."""
        if self._loop is not None and self._stop is not None:
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def url(self) -> str:
        """The URL phones connect to."""
        scheme = 'wss' if self.settings.tls_cert else 'ws'
        return f'{scheme}://{self.settings.host}:{self.port}{PATH}'

    def devices(self) -> list[str]:
        """Devices with a live session."""
        with self._lock:
            return sorted(self._sessions)

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        loop.set_exception_handler(self._loop_exception)
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        finally:
            loop.close()

    def _loop_exception(self, loop: asyncio.AbstractEventLoop,
                        context: dict[str, object]) -> None:
        self.internal_errors += 1
        self._log.error('phone bridge event loop error: %s', context.get('message'),
                        exc_info=context.get('exception'))  # type: ignore[arg-type]

    def _ssl_context(self) -> ssl.SSLContext | None:
        if not self.settings.tls_cert:
            return None
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        context.load_cert_chain(self.settings.tls_cert, self.settings.tls_key)
        return context

    async def _main(self) -> None:
        self._stop = asyncio.Event()
        try:
            server = await serve(
                self._handle, self.settings.host, self.settings.port,
                max_size=self.settings.max_message_bytes, ssl=self._ssl_context(),
                ping_interval=None, close_timeout=1.0, compression=None,
                max_queue=64,
            )
        except (OSError, ssl.SSLError) as exc:
            self._start_error = exc
            self._started.set()
            return
        self._server = server
        self.port = int(next(iter(server.sockets)).getsockname()[1])
        self._started.set()
        await self._stop.wait()
        server.close(close_connections=False)
        with self._lock:
            sessions = list(self._sessions.values())
        for session in sessions:
            await session.ws.close(codes.CLOSE_SHUTDOWN, 'bridge stopping')
        await server.wait_closed()

    # ---- sending (any thread) ----------------------------------------------------------

    def send(self, device: str, message: ServerMessage) -> bool:
        """Queue a message for a device's phone; False if it has no live session."""
        with self._lock:
            session = self._sessions.get(device)
        if session is None:
            return False
        data = encode(message)
        with contextlib.suppress(RuntimeError):   # loop already closed: nothing to send to
            session.loop.call_soon_threadsafe(session.enqueue, data)
        return True

    def broadcast(self, message: ServerMessage) -> int:
        """Queue a message for every live phone; returns how many."""
        data = encode(message)
        with self._lock:
            sessions = list(self._sessions.values())
        for session in sessions:
            with contextlib.suppress(RuntimeError):
                session.loop.call_soon_threadsafe(session.enqueue, data)
        return len(sessions)

    # ---- one connection ----------------------------------------------------------------

    async def _handle(self, ws: ServerConnection) -> None:
        try:
            await self._serve(ws)
        except websockets.ConnectionClosed:
            pass
        except Exception:
            self.internal_errors += 1
            self._log.exception('phone bridge session failed')
            with contextlib.suppress(Exception):
                await ws.close(1011, 'internal error')

    async def _refuse(self, ws: ServerConnection, code: int, reason: str) -> None:
        self._log.warning('refused %s: %d %s', ws.remote_address, code, reason)
        await ws.close(code, reason[:120])

    async def _serve(self, ws: ServerConnection) -> None:
        if ws.request is None or ws.request.path.split('?', 1)[0] != PATH:
            path = ws.request.path if ws.request is not None else '?'
            await self._refuse(ws, codes.CLOSE_BAD_PATH, f'unknown path {path!r}: use {PATH}')
            return
        try:
            async with asyncio.timeout(self.settings.hello_timeout_s):
                data = await ws.recv()
        except TimeoutError:
            await self._refuse(ws, codes.CLOSE_HELLO_TIMEOUT,
                               f'no hello within {self.settings.hello_timeout_s:g} s')
            return
        hello = await self._check_hello(ws, data)
        if hello is None:
            return
        now = time.time_ns()
        info = SessionInfo(device=hello.device, session=uuid.uuid4().hex, camera=hello.camera,
                           tcp_in_camera=hello.tcp_in_camera, rig=hello.rig,
                           arm=hello.arm, user=hello.user, connected_ns=now)
        loop = asyncio.get_running_loop()
        s = self.settings
        session = _Session(
            info=info, ws=ws, loop=loop, outbox=asyncio.Queue(OUTBOX_DEPTH),
            frames=TokenBucket(s.max_frames_per_s, max(1.0, s.max_frames_per_s)),
            messages=TokenBucket(s.max_messages_per_s, max(1.0, s.max_messages_per_s)),
            error_replies=TokenBucket(ERROR_REPLIES_PER_S, ERROR_REPLIES_PER_S),
            last_pong_ns=now,
        )
        with self._lock:
            if hello.device in self._sessions:
                duplicate = True
            else:
                duplicate = False
                self._sessions[hello.device] = session
        if duplicate:
            await self._refuse(ws, codes.CLOSE_DUPLICATE_DEVICE,
                               f'device {hello.device!r} already has a live session')
            return
        reason = 'closed'
        try:
            self._sink.session_started(info)
            self._log.info('phone %s connected from %s (session %s)', info.device,
                           ws.remote_address, info.session)
            session.enqueue(encode(Welcome(
                session=info.session, server_time_ns=time.time_ns(),
                pred_horizon=s.pred_horizon, exec_horizon=s.exec_horizon,
                action_dt=s.action_dt, model_version=self.model_version)))
            reason = await self._run_session(session)
        finally:
            with self._lock:
                self._sessions.pop(info.device, None)
            self._end(session, reason)

    async def _check_hello(self, ws: ServerConnection, data: bytes | str) -> Hello | None:
        if isinstance(data, str):
            await self._refuse(ws, codes.CLOSE_BAD_HELLO,
                               'hello must be a binary frame holding msgpack, not text')
            return None
        try:
            raw = unpack(data)
        except ProtocolError as exc:
            await self._refuse(ws, codes.CLOSE_BAD_HELLO, exc.message)
            return None
        if raw['type'] != 'hello':
            await self._refuse(ws, codes.CLOSE_BAD_HELLO,
                               f"first message must be hello, got {raw['type']!r}")
            return None
        protocol = raw.get('protocol')
        if protocol != PROTOCOL_VERSION or isinstance(protocol, bool):
            await self._refuse(ws, codes.CLOSE_UNSUPPORTED_PROTOCOL,
                               f'protocol {protocol!r} is not supported; this server speaks '
                               f'{PROTOCOL_VERSION}')
            return None
        token = raw.get('token')
        if not isinstance(token, str) or not hmac.compare_digest(token.encode(), self._token):
            await asyncio.sleep(BAD_TOKEN_DELAY_S)     # slows down guessing
            await self._refuse(ws, codes.CLOSE_BAD_TOKEN, 'bad token')
            return None
        try:
            hello = parse_client(raw)
        except ProtocolError as exc:
            await self._refuse(ws, codes.CLOSE_BAD_HELLO, exc.message)
            return None
        assert isinstance(hello, Hello)
        return hello

    async def _run_session(self, session: _Session) -> str:
        writer = asyncio.create_task(self._write(session))
        pinger = asyncio.create_task(self._ping(session))
        try:
            async for data in session.ws:
                rx_ns = time.time_ns()
                try:
                    self._receive(session, data, rx_ns)
                except ProtocolError as exc:
                    self._reply_error(session, exc.code, exc.message, exc.seq, rx_ns)
                except Exception:
                    self.internal_errors += 1
                    self._log.exception('phone bridge: message from %s broke the bridge',
                                        session.info.device)
                    self._reply_error(session, codes.INTERNAL,
                                      'the bridge failed on this message (a bug: it is '
                                      'logged); the message was dropped', None, rx_ns)
            return 'closed'
        except websockets.ConnectionClosed:
            return 'disconnected'
        finally:
            pinger.cancel()
            writer.cancel()
            for task in (pinger, writer):
                with contextlib.suppress(asyncio.CancelledError, websockets.ConnectionClosed):
                    await task

    def _end(self, session: _Session, reason: str) -> None:
        info = session.info
        code = session.ws.close_code
        if code not in (None, 1000, 1001) or reason == 'disconnected':
            reason = 'disconnected'
        if session.active_episode is not None:
            active = session.active_episode
            self._sink.episode(info, EpisodeEvent(
                action='abort', episode=active.episode, device=info.device,
                stamp_ns=time.time_ns(), kind=active.kind,  # type: ignore[arg-type]
                task=active.task, scene=active.scene, user=info.user, rig=info.rig,
                arm=info.arm, model_version=self.model_version, reason='disconnected'))
        self._sink.session_ended(info, reason)
        if session.dropped_out:
            self._log.warning('phone %s did not read fast enough: %d messages to it were '
                              'dropped', info.device, session.dropped_out)
        self._log.info('phone %s gone (close code %s)', info.device, code)

    async def _write(self, session: _Session) -> None:
        while True:
            data = await session.outbox.get()
            await session.ws.send(data)

    async def _ping(self, session: _Session) -> None:
        start = time.monotonic()
        while True:
            now_ns = time.time_ns()
            if now_ns - session.last_pong_ns > self.settings.ping_timeout_s * 1e9:
                self._log.warning('phone %s answered no ping for %.1f s: closing',
                                  session.info.device, self.settings.ping_timeout_s)
                await session.ws.close(codes.CLOSE_PING_TIMEOUT,
                                       f'no pong within {self.settings.ping_timeout_s:g} s')
                return
            ping_id = session.next_ping
            session.next_ping += 1
            session.pings[ping_id] = now_ns
            while len(session.pings) > 256:
                session.pings.popitem(last=False)
            session.enqueue(encode(Ping(id=ping_id, server_ns=now_ns)))
            burst = time.monotonic() - start < SYNC_BURST_S
            await asyncio.sleep(min(SYNC_BURST_INTERVAL_S, self.settings.ping_interval_s)
                                if burst else self.settings.ping_interval_s)

    def _reply_error(self, session: _Session, code: str, message: str, seq: int | None,
                     now_ns: int) -> None:
        if session.error_replies.take(now_ns):
            session.enqueue(encode(Error(code=code, message=message, seq=seq)))

    # ---- one message -------------------------------------------------------------------

    def _receive(self, session: _Session, data: bytes | str, rx_ns: int) -> None:
        if isinstance(data, str):
            raise ProtocolError(codes.MALFORMED, 'text frames are not part of protocol v1: '
                                'send one binary frame holding msgpack')
        session.messages.check(rx_ns, 'messages')
        message = parse_client(unpack(data))
        if isinstance(message, Frame):
            self._frame(session, message, rx_ns)
        elif isinstance(message, Pong):
            self._pong(session, message, rx_ns)
        elif isinstance(message, Episode):
            self._episode(session, message, rx_ns)
        elif isinstance(message, Intervene):
            self._sink.intervene(session.info, self._map_event(session, message.stamp_ns, rx_ns))
        elif isinstance(message, RobotBase):
            stamp = (rx_ns if message.stamp_ns is None
                     else self._map_event(session, message.stamp_ns, rx_ns))
            self._sink.robot_base(session.info, arkit_to_world(pose_matrix(message.pose)),
                                  stamp)
        else:
            raise ProtocolError(codes.MALFORMED, 'hello was already received in this session')

    def _frame(self, session: _Session, frame: Frame, rx_ns: int) -> None:
        session.frames.check(rx_ns, 'frames', frame.seq)
        if session.clock.estimate is None:
            raise ProtocolError(codes.NOT_SYNCED, 'frame before the first pong: answer the '
                                'server pings before streaming', frame.seq)
        stamp = session.clock.to_server_ns(frame.stamp_ns)
        self._check_fresh(stamp, rx_ns, frame.seq)
        new_names = set(frame.extras) - session.extras_names
        if new_names and len(session.extras_names | new_names) > MAX_EXTRAS_NAMES:
            raise ProtocolError(codes.MALFORMED, f'a device may use at most {MAX_EXTRAS_NAMES} '
                                'extras names', frame.seq)
        session.order.check(frame)
        session.extras_names |= new_names
        self._sink.frame(session.info, WorldFrame(
            seq=frame.seq, stamp_ns=stamp, received_ns=rx_ns,
            tcp_pose=tcp_from_arkit_camera7(frame.camera_pose, session.info.tcp_in_camera),
            camera_pose=frame.camera_pose, tracking=frame.tracking, features=frame.features,
            gripper_width=frame.gripper_width, image=frame.image, extras=dict(frame.extras)))

    @staticmethod
    def _check_fresh(stamp: int, rx_ns: int, seq: int | None) -> None:
        if stamp < rx_ns - MAX_PAST_S * 1e9 or stamp > rx_ns + MAX_FUTURE_S * 1e9:
            raise ProtocolError(codes.STALE_FRAME, f'stamp maps to {(stamp - rx_ns) / 1e9:+.3f} '
                                f's from now; allowed -{MAX_PAST_S:g} s … +{MAX_FUTURE_S:g} s',
                                seq)

    def _map_event(self, session: _Session, stamp_ns: int, rx_ns: int) -> int:
        if session.clock.estimate is None:
            return rx_ns
        stamp = session.clock.to_server_ns(stamp_ns)
        self._check_fresh(stamp, rx_ns, None)
        return stamp

    def _pong(self, session: _Session, pong: Pong, rx_ns: int) -> None:
        sent = session.pings.pop(pong.id, None)
        if sent is None or sent != pong.server_ns:
            raise ProtocolError(codes.MALFORMED, f'pong {pong.id} answers no ping of this '
                                'session (id and server_ns must be echoed)')
        try:
            session.clock.add(ClockSample(sent, pong.client_rx_ns, pong.client_tx_ns, rx_ns))
        except ClockError as exc:
            raise ProtocolError(codes.MALFORMED, f'pong {pong.id}: {exc}') from exc
        session.last_pong_ns = rx_ns

    def _episode(self, session: _Session, episode: Episode, rx_ns: int) -> None:
        stamp = (rx_ns if episode.stamp_ns is None
                 else self._map_event(session, episode.stamp_ns, rx_ns))
        info = session.info
        if episode.action == 'start':
            session.active_episode = episode
        elif (session.active_episode is not None
              and session.active_episode.episode == episode.episode):
            session.active_episode = None
        self._sink.episode(info, EpisodeEvent(
            action=episode.action, episode=episode.episode,  # type: ignore[arg-type]
            device=info.device, stamp_ns=stamp, kind=episode.kind,  # type: ignore[arg-type]
            task=episode.task, scene=episode.scene, user=info.user, rig=info.rig,
            arm=info.arm, model_version=self.model_version))

    def clock_of(self, device: str) -> ClockEstimator | None:
        """The clock estimator of a device's live session (for diagnostics and tests)."""
        with self._lock:
            session = self._sessions.get(device)
        return None if session is None else session.clock


def generate_token() -> str:
    """A random pairing token (URL-safe, 128 bits)."""
    return secrets.token_urlsafe(16)

