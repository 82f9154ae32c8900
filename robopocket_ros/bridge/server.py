"""Protocol v1 server: WebSocket transport, TLS, the hello handshake, outboxes, pings.

The server runs an asyncio loop in its own thread. Each phone that passes its hello gets a
:class:`~robopocket_ros.bridge.session.PhoneSession`, which applies the per-message rules;
what the phones send comes out of it, checked and converted into server time and ROS world,
through a :class:`BridgeSink` (the ROS node implements it with publishers). What goes back
to the phones is handed in from any thread with :meth:`PhoneBridgeServer.send` /
:meth:`PhoneBridgeServer.broadcast`.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hmac
import json
import logging
import math
import os
import resource
import secrets
import ssl
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import websockets
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from robopocket_ros.bridge.credentials import RELOAD_PERIOD_S, CredentialStore
from robopocket_ros.bridge.devices import DeviceBook
from robopocket_ros.bridge.errors import BridgeError, DeviceRefusedError
from robopocket_ros.bridge.gate import MAX_CLOSE_REASON, HelloGate, RefusalLog, Ticket
from robopocket_ros.bridge.session import (
    INTERNAL_ERROR,
    BridgeSink,
    HeldFrame,
    PhoneSession,
    SessionInfo,
    SessionStats,
    SessionView,
    WorldFrame,
)
from robopocket_ros.protocol import (
    PATH,
    PRE_AUTH_LIMITS,
    PROTOCOL_VERSION,
    EpisodeAck,
    Foresight,
    Hello,
    ProtocolError,
    ServerMessage,
    Welcome,
    encode,
    parse_client,
    unpack,
)
from robopocket_ros.protocol import errors as codes
from robopocket_ros.protocol.errors import clip
from robopocket_ros.util.config_meta import setting
from robopocket_ros.web import PAGE_PATHS, WebSite
from robopocket_ros.web.site import SECURITY_HEADERS

__all__ = ['BridgeSettings', 'BridgeSink', 'PhoneBridgeServer', 'SessionInfo', 'WorldFrame',
           'generate_token']

LOG = logging.getLogger(__name__)

HELLO_TIMEOUT_S = 5.0
SYNC_BURST_S = 2.0
"""For this long after the welcome the server pings every SYNC_BURST_INTERVAL_S."""
SYNC_BURST_INTERVAL_S = 0.02
OUTBOX_DEPTH = 256
"""Messages queued for one phone; the oldest is dropped when the phone does not read."""
BAD_TOKEN_DELAY_S = 0.5
"""A bad token is answered (4001) only after this long, to slow down guessing."""
PRE_AUTH_MAX_BYTES = 64 * 1024
"""Largest message of a connection whose hello has not passed yet (bigger: close 1009)."""
FD_RESERVE = 64
"""File descriptors kept free beyond the connections (DDS, logs, bags): connections beyond
RLIMIT_NOFILE minus the fds open at start minus this are closed at once (1013)."""
DASHBOARD_PATH = '/dashboard/v1'
"""The fleet dashboard's WebSocket (docs/dashboard.md)."""
DASHBOARD_PERIOD_S = 1.0
"""A dashboard viewer gets a snapshot this often."""
MAX_DASHBOARDS = 8
"""Dashboard viewers at once (more: 1013)."""
DASHBOARD_SEND_TIMEOUT_S = 5.0
"""A viewer that takes no snapshot for this long is closed (1013)."""
START_CHECK_INTERVAL_S = 0.1
"""How often each session looks for a start that no dataset writer acknowledged."""
LOOP_ERROR_LOG_PERIOD_S = 10.0
"""Event loop errors (e.g. accept() out of fds) are logged once per period, then counted."""


@dataclass(frozen=True)
class BridgeSettings:
    """Everything the server needs to know (the node fills it from ROS parameters)."""

    token: str = setting('', "pairing token phones must send in hello; '' makes the server "
                         'generate a random one (there is no unauthenticated mode)')
    credentials: str = setting('', 'per-device credentials file (robopocket pair --device '
                               'NAME --credentials FILE): a device in it needs its own token, '
                               "reloaded on change; '': the pairing token only")
    host: str = setting('127.0.0.1', 'interface to listen on (0.0.0.0: every interface, for '
                        'phones on the lab Wi-Fi; 127.0.0.1: this machine only)')
    port: int = setting(8765, 'TCP port of ws://HOST:PORT/v1 (0: any free port)',
                        range=(0, 65535))
    max_message_bytes: int = setting(8 * 1024 * 1024, 'largest message accepted (bigger: '
                                     'close 1009)', range=(1024, 256 * 1024 * 1024))
    tls_cert: str = setting('', 'PEM certificate file: serve wss:// (with tls_key)')
    tls_key: str = setting('', 'PEM private key file of tls_cert')
    ping_interval_s: float = setting(0.1, 'seconds between clock pings (every 0.02 s for the '
                                     'first 2 s of a session)', range=(0.01, 10.0))
    ping_timeout_s: float = setting(3.0, 'close a session (4010) whose phone answered no '
                                    'ping for this long', range=(0.1, 600.0))
    max_frames_per_s: float = setting(120.0, 'frames per second a session may send (more: '
                                      'rate_limited)', range=(1.0, 100000.0))
    max_messages_per_s: float = setting(400.0, 'messages of any type per second a session '
                                        'may send (more: rate_limited)', range=(1.0, 1e6))
    feedback_rate_hz: float = setting(10.0, 'most validator feedbacks per second per phone '
                                      '(a change of valid goes at once)', range=(0.1, 1000.0))
    pred_horizon: int = setting(16, 'foresight waypoints per query (sent in welcome)',
                                range=(1, 1024))
    exec_horizon: int = setting(8, 'waypoints executed per query (sent in welcome)',
                                range=(1, 1024))
    action_dt: float = setting(0.1, 'seconds between foresight waypoints (sent in welcome)',
                               range=(0.001, 10.0))
    hello_timeout_s: float = setting(HELLO_TIMEOUT_S, 'close a connection that sent no hello '
                                     'for this long (s)', range=(0.1, 600.0))
    max_devices: int = setting(32, 'device names with a live session or recent state (topics) '
                               'at a time; a hello for another name is closed 4012',
                               range=(1, 4096))
    devices: list[str] = setting([], 'serve only these device names ([] = any name); another '
                                 'name is closed 4011')
    idle_device_s: float = setting(300.0, "destroy a device's topics once it has had no "
                                   'session for this long (s)', range=(0.0, 86400.0))
    web: bool = setting(True, 'serve the web phone (GET /) and the fleet dashboard (GET '
                        '/dashboard, WebSocket /dashboard/v1) on this host and port; false: '
                        'plain HTTP requests get 404')
    start_ack_timeout_s: float = setting(2.0, 'a start that no dataset writer acknowledges '
                                         'within this long (s) while none hears the device '
                                         'is given up: error not_ready', range=(0.1, 600.0))
    start_ack_patience_s: float = setting(30.0, 'how long (s) a start waits for a dataset '
                                          'writer that hears the device but is slow to '
                                          'acknowledge (the take stays open) before it is '
                                          'given up: error not_ready', range=(0.1, 3600.0))

    def __post_init__(self) -> None:
        if bool(self.tls_cert) != bool(self.tls_key):
            raise BridgeError('tls_cert and tls_key go together: set both or neither')


@dataclass
class _Outbox:
    """What waits to be sent to one phone; drops the oldest when the phone does not read."""

    queue: asyncio.Queue[bytes]
    dropped: int = 0

    def put(self, data: bytes) -> None:
        """Queue bytes for the phone."""
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(data)

    def reply(self, message: ServerMessage) -> None:
        """Queue a message for the phone (the session's way out)."""
        self.put(encode(message))


@dataclass(frozen=True)
class _Connection:
    """One phone's transport: its socket and outbox, and the session rules it feeds."""

    ws: ServerConnection
    loop: asyncio.AbstractEventLoop
    outbox: _Outbox
    session: PhoneSession


class PhoneBridgeServer:
    """The protocol v1 WebSocket server in its own thread; one session per device name."""

    def __init__(self, settings: BridgeSettings, sink: BridgeSink,
                 log: logging.Logger | None = None,
                 dashboard: Callable[[], str] | None = None) -> None:
        """``dashboard`` gives the fleet dashboard's current snapshot (JSON text); without
        it, or with ``settings.web`` false, there is no dashboard WebSocket."""
        self.settings = settings
        self._dashboard = dashboard if settings.web else None
        self._dashboards = 0
        self._sink = sink
        self._log = log or LOG
        self.token = settings.token or generate_token()
        """The pairing token: the settings' one, or a random one if they have none."""
        self._token = self.token.encode()
        self._credentials: CredentialStore | None = None
        if settings.credentials:
            self._credentials = CredentialStore(settings.credentials)
            self._credentials.load()
        self._credentials_error = ''
        self._site = WebSite.packaged() if settings.web else None
        self._connections: dict[str, _Connection] = {}
        self._gate = HelloGate()
        self._book = DeviceBook(settings.max_devices, settings.devices,
                                round(settings.idle_device_s * 1e9))
        self._entities = ThreadPoolExecutor(1, thread_name_prefix='phone-bridge-entities')
        """Creates and destroys the sink's ROS entities off the loop, one job at a time, in
        the order the loop submits them (a device's destruction before its next creation)."""
        self.max_connections = 0
        """Connections served at once (sessions and hellos), from RLIMIT_NOFILE at start."""
        self._open = 0
        self._loop_errors_since = -math.inf
        self._loop_errors_unlogged = 0
        self._refusals = RefusalLog(self._log)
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
        self.max_connections = max(1, raise_fd_limit() - _open_fds() - FD_RESERVE)
        self._thread = threading.Thread(target=self._run, name='phone-bridge', daemon=True)
        self._thread.start()
        if not self._started.wait(timeout):
            raise BridgeError('phone bridge server did not start in time')
        if self._start_error is not None:
            raise BridgeError(f'phone bridge cannot listen on {self.settings.host}:'
                              f'{self.settings.port}: {self._start_error}'
                              ) from self._start_error

    def stop(self, timeout: float = 5.0) -> None:
        """Close every session (1001) and stop the thread."""
        if self._loop is not None and self._stop is not None:
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(timeout)
        self._entities.shutdown(wait=False, cancel_futures=True)

    @property
    def url(self) -> str:
        """The URL phones connect to."""
        scheme = 'wss' if self.settings.tls_cert else 'ws'
        return f'{scheme}://{self.settings.host}:{self.port}{PATH}'

    @property
    def page_url(self) -> str | None:
        """The web phone's address (without device or token), None when not served."""
        if self._site is None:
            return None
        scheme = 'https' if self.settings.tls_cert else 'http'
        return f'{scheme}://{self.settings.host}:{self.port}{PAGE_PATHS[0]}'

    def set_recording_room(self, devices: int | None) -> None:
        """How many more devices the dataset writer can record (None: unknown); at 0 a
        hello for a new device name is closed 4012 (any thread: one int assignment)."""
        self._book.recording_room = devices

    def devices(self) -> list[str]:
        """Devices with a live session."""
        with self._lock:
            return sorted(self._connections)

    def stats(self) -> dict[str, SessionStats]:
        """What each live session's phone has sent so far (a copy)."""
        with self._lock:
            return {device: dataclasses.replace(conn.session.stats)
                    for device, conn in self._connections.items()}

    def sessions(self) -> list[SessionView]:
        """Every live session: its hello, its stats (a copy) and the take it records."""
        with self._lock:
            connections = list(self._connections.values())
        return [SessionView(conn.session.info, dataclasses.replace(conn.session.stats),
                            None if conn.session.active_episode is None
                            else conn.session.active_episode.episode)
                for conn in connections]

    def _partner(self, info: SessionInfo) -> PhoneSession | None:
        """The live session of the other arm of ``info``'s rig (None: not a rig arm, or no
        phone of the other arm is connected)."""
        if not info.rig or info.arm == 'single':
            return None
        with self._lock:
            return next((conn.session for conn in self._connections.values()
                         if conn.session.info.rig == info.rig
                         and conn.session.info.arm not in ('single', info.arm)), None)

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
        """Count every event loop error; log the first of each period with its traceback
        (a flood, such as accept() out of fds, costs one line per period)."""
        self.internal_errors += 1
        now = time.monotonic()
        if now - self._loop_errors_since < LOOP_ERROR_LOG_PERIOD_S:
            self._loop_errors_unlogged += 1
            return
        self._flush_loop_errors()
        self._loop_errors_since = now
        exc = context.get('exception')
        self._log.error('phone bridge event loop error: %s', context.get('message'),
                        exc_info=exc if isinstance(exc, BaseException) else None)

    def _flush_loop_errors(self) -> None:
        if self._loop_errors_unlogged:
            self._log.error('phone bridge: %d more event loop errors in %g s (the first one '
                            'is logged above)', self._loop_errors_unlogged,
                            LOOP_ERROR_LOG_PERIOD_S)
            self._loop_errors_unlogged = 0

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
                max_size=PRE_AUTH_MAX_BYTES, ssl=self._ssl_context(),
                process_request=self._http_request,
                open_timeout=self.settings.hello_timeout_s,
                ping_interval=None, close_timeout=1.0, compression=None,
                max_queue=16,
            )
        except (OSError, ssl.SSLError) as exc:
            self._start_error = exc
            self._started.set()
            return
        self._server = server
        self.port = int(next(iter(server.sockets)).getsockname()[1])
        self._started.set()
        tasks = [asyncio.create_task(self._expire_devices())]
        if self._credentials is not None:
            tasks.append(asyncio.create_task(self._watch_credentials(self._credentials)))
        await self._stop.wait()
        for task in tasks:
            task.cancel()
        server.close(close_connections=False)
        with self._lock:
            connections = list(self._connections.values())
        for conn in connections:
            await conn.ws.close(codes.CLOSE_SHUTDOWN, 'bridge stopping')
        await server.wait_closed()
        self._refusals.flush()
        self._flush_loop_errors()

    def _http_request(self, ws: ServerConnection, request: Request) -> Response | None:
        """A WebSocket upgrade goes on to the protocol (any path: a wrong one is closed 4004
        there); a plain GET gets a file of the web phone, or 404."""
        if 'websocket' in request.headers.get('Upgrade', '').lower():
            return None
        file = self._site.lookup(request.path) if self._site is not None else None
        if file is None:
            return ws.respond(404, 'not found\n')
        headers = Headers(SECURITY_HEADERS)
        headers['Content-Type'] = file.content_type
        headers['Content-Length'] = str(len(file.body))
        headers['Connection'] = 'close'
        return Response(200, 'OK', headers, file.body)

    def _in_worker(self, job: Callable[..., None], *args: object) -> asyncio.Future[None]:
        """Run a sink call that creates or destroys ROS entities in the worker thread."""
        return asyncio.get_running_loop().run_in_executor(self._entities, job, *args)

    async def _expire_devices(self) -> None:
        """Destroy the entities of devices idle for ``idle_device_s``."""
        period = min(1.0, max(0.05, self.settings.idle_device_s / 4))
        while True:
            await asyncio.sleep(period)
            # Submitted together, before any await: a hello for one of these names that
            # comes next has its entities created after they were destroyed.
            devices = self._book.expire(time.monotonic_ns())
            jobs = [self._in_worker(self._sink.device_idle, device) for device in devices]
            results = await asyncio.gather(*jobs, return_exceptions=True)
            for device, result in zip(devices, results, strict=True):
                if isinstance(result, Exception):
                    self.internal_errors += 1
                    self._log.error('phone bridge: destroying the topics of %s failed: %r',
                                    device, result)

    async def _watch_credentials(self, store: CredentialStore) -> None:
        """Reload the credentials file when it changes; close the live session of every
        device whose credential went or changed (4013)."""
        while True:
            await asyncio.sleep(RELOAD_PERIOD_S)
            try:
                changed = store.reload()
            except BridgeError as exc:
                if str(exc) != self._credentials_error:
                    self._log.error('phone bridge: %s; the credentials loaded before stay in '
                                    'force', exc)
                    self._credentials_error = str(exc)
                continue
            self._credentials_error = ''
            for device in sorted(changed):
                with self._lock:
                    conn = self._connections.get(device)
                self._log.info('phone bridge: the credential of %s was %s', device,
                               'rotated' if store.has(device) else 'revoked')
                if conn is not None:
                    await conn.ws.close(codes.CLOSE_REVOKED, 'credential revoked or rotated')

    # ---- sending (any thread) ----------------------------------------------------------

    def send(self, device: str, message: ServerMessage) -> bool:
        """Queue a message for a device's phone; False if it has no live session. A
        foresight's sampled plans go only to a phone whose hello asked for them."""
        with self._lock:
            conn = self._connections.get(device)
        if conn is None:
            return False
        if (isinstance(message, Foresight) and message.samples is not None
                and not conn.session.info.want_samples):
            message = dataclasses.replace(message, samples=None)
        data = encode(message)
        with contextlib.suppress(RuntimeError):   # loop already closed: nothing to send to
            if isinstance(message, EpisodeAck):
                conn.loop.call_soon_threadsafe(_relay_ack, conn, message, data)
            else:
                conn.loop.call_soon_threadsafe(conn.outbox.put, data)
        return True

    def broadcast(self, message: ServerMessage) -> int:
        """Queue a message for every live phone; returns how many."""
        data = encode(message)
        with self._lock:
            connections = list(self._connections.values())
        for conn in connections:
            with contextlib.suppress(RuntimeError):
                conn.loop.call_soon_threadsafe(conn.outbox.put, data)
        return len(connections)

    # ---- one connection ----------------------------------------------------------------

    async def _handle(self, ws: ServerConnection) -> None:
        self._open += 1
        try:
            if self._open > self.max_connections:
                await self._refuse(ws, codes.CLOSE_TRY_AGAIN, 'the bridge serves '
                                   f'{self.max_connections} connections at most (its fd '
                                   'limit): try again later')
                return
            ticket = self._gate.admit(_address(ws))
            if ticket is None:
                await self._refuse(ws, codes.CLOSE_TRY_AGAIN, 'too many connections wait for '
                                   'their hello: try again later')
                return
            try:
                await self._serve(ws, ticket)
            finally:
                ticket.release()
        except websockets.ConnectionClosed:
            pass
        except Exception:
            self.internal_errors += 1
            self._log.exception('phone bridge session failed')
            with contextlib.suppress(Exception):
                await ws.close(1011, 'internal error')
        finally:
            self._open -= 1

    async def _refuse(self, ws: ServerConnection, code: int, reason: str) -> None:
        reason = clip(reason, MAX_CLOSE_REASON)
        self._refusals.refused(_address(ws), code, reason)
        # A close reason is at most 123 bytes of UTF-8; a peer's text may be wide.
        await ws.close(code, reason.encode()[:MAX_CLOSE_REASON].decode(errors='ignore'))

    async def _serve(self, ws: ServerConnection, ticket: Ticket) -> None:
        path = ws.request.path.split('?', 1)[0] if ws.request is not None else '?'
        if path == DASHBOARD_PATH and self._dashboard is not None:
            await self._serve_dashboard(ws, ticket)
            return
        if path != PATH:
            await self._refuse(ws, codes.CLOSE_BAD_PATH, f'unknown path {path!r}: use {PATH}')
            return
        try:
            async with asyncio.timeout(self.settings.hello_timeout_s):
                data = await ws.recv()
        except TimeoutError:
            await self._refuse(ws, codes.CLOSE_HELLO_TIMEOUT,
                               f'no hello within {self.settings.hello_timeout_s:g} s')
            return
        hello = await self._check_hello(ws, data, ticket.address)
        ticket.release()
        if hello is None:
            return
        ws.protocol.max_message_size = self.settings.max_message_bytes
        info = SessionInfo(device=hello.device, session=uuid.uuid4().hex, camera=hello.camera,
                           tcp_in_camera=hello.tcp_in_camera, rig=hello.rig,
                           arm=hello.arm, user=hello.user, connected_ns=time.time_ns(),
                           want_samples=hello.want_samples)
        s = self.settings
        with self._lock:
            duplicate = hello.device in self._connections
        if duplicate:
            await self._refuse(ws, codes.CLOSE_DUPLICATE_DEVICE,
                               f'device {hello.device!r} already has a live session')
            return
        try:
            device = self._book.admit(hello.device)
        except DeviceRefusedError as exc:
            await self._refuse(ws, exc.code, exc.message)
            return
        outbox = _Outbox(asyncio.Queue(OUTBOX_DEPTH))
        # the welcome goes first: a broadcast (``model``) may reach the outbox as soon as
        # the connection is registered below
        outbox.reply(Welcome(
            session=info.session, server_time_ns=time.time_ns(),
            pred_horizon=s.pred_horizon, exec_horizon=s.exec_horizon,
            action_dt=s.action_dt, model_version=self.model_version))
        conn = _Connection(ws=ws, loop=asyncio.get_running_loop(), outbox=outbox,
                           session=PhoneSession(
                               info, self._sink, outbox.reply,
                               max_frames_per_s=s.max_frames_per_s,
                               max_messages_per_s=s.max_messages_per_s,
                               start_ack_timeout_s=s.start_ack_timeout_s,
                               start_ack_patience_s=s.start_ack_patience_s,
                               model_version=lambda: self.model_version, device=device,
                               partner=lambda: self._partner(info)))
        with self._lock:
            self._connections[hello.device] = conn
        reason = 'closed'
        try:
            await self._in_worker(self._sink.session_started, info)
            self._log.info('phone %s connected from %s (session %s)', info.device,
                           ticket.address, info.session)
            reason = await self._run_session(conn)
        finally:
            with self._lock:
                self._connections.pop(info.device, None)
            self._end(conn, reason)
            self._book.ended(info.device, time.monotonic_ns())

    async def _check_hello(self, ws: ServerConnection, data: bytes | str, address: str
                           ) -> Hello | None:
        if isinstance(data, str):
            await self._refuse(ws, codes.CLOSE_BAD_HELLO,
                               'hello must be a binary frame holding msgpack, not text')
            return None
        try:
            raw = unpack(data, PRE_AUTH_LIMITS)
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
        device = raw.get('device')
        if not await self._token_ok(ws, raw.get('token'), address,
                                    device if isinstance(device, str) else None):
            return None
        try:
            hello = parse_client(raw)
        except ProtocolError as exc:
            await self._refuse(ws, codes.CLOSE_BAD_HELLO, exc.message)
            return None
        assert isinstance(hello, Hello)
        return hello

    async def _token_ok(self, ws: ServerConnection, token: object, address: str,
                        device: str | None = None) -> bool:
        """Whether ``token`` opens a session: the device's own credential's token when the
        credentials file has ``device``, else the pairing token; refuses the connection
        (4001) if not, within the bad-token budgets and after the delay that slows down
        guessing."""
        if not self._gate.may_try_token(address, time.monotonic_ns()):
            await self._refuse(ws, codes.CLOSE_BAD_TOKEN, 'too many bad tokens: wait before '
                               'trying again')
            return False
        if not isinstance(token, str) or not self._token_matches(token, device):
            self._gate.bad_token(address, time.monotonic_ns())
            await asyncio.sleep(BAD_TOKEN_DELAY_S)
            await self._refuse(ws, codes.CLOSE_BAD_TOKEN, 'bad token')
            return False
        self._gate.passed(address, time.monotonic_ns())
        return True

    def _token_matches(self, token: str, device: str | None) -> bool:
        store = self._credentials
        if device is not None and store is not None and store.has(device):
            return store.check(device, token)
        return hmac.compare_digest(token.encode(), self._token)

    async def _serve_dashboard(self, ws: ServerConnection, ticket: Ticket) -> None:
        """A dashboard viewer: a JSON ``{"token": …}`` text frame first, then a snapshot
        every DASHBOARD_PERIOD_S until it goes (or stops reading: 1013)."""
        assert self._dashboard is not None
        try:
            async with asyncio.timeout(self.settings.hello_timeout_s):
                data = await ws.recv()
        except TimeoutError:
            await self._refuse(ws, codes.CLOSE_HELLO_TIMEOUT,
                               f'no token within {self.settings.hello_timeout_s:g} s')
            return
        try:
            login = json.loads(data) if isinstance(data, str) else None
        except json.JSONDecodeError:
            login = None
        if not isinstance(login, dict):
            await self._refuse(ws, codes.CLOSE_BAD_HELLO, 'send {"token": TOKEN} as a JSON '
                               'text frame first')
            return
        if not await self._token_ok(ws, login.get('token'), ticket.address):
            return
        ticket.release()
        if self._dashboards >= MAX_DASHBOARDS:
            await self._refuse(ws, codes.CLOSE_TRY_AGAIN, f'{MAX_DASHBOARDS} dashboards are '
                               'open already: try again later')
            return
        self._dashboards += 1
        try:
            while True:
                try:
                    await asyncio.wait_for(ws.send(self._dashboard()), DASHBOARD_SEND_TIMEOUT_S)
                except TimeoutError:
                    await ws.close(codes.CLOSE_TRY_AGAIN, 'the dashboard did not read')
                    return
                await asyncio.sleep(DASHBOARD_PERIOD_S)
        finally:
            self._dashboards -= 1

    async def _run_session(self, conn: _Connection) -> str:
        tasks = [asyncio.create_task(self._write(conn)), asyncio.create_task(self._ping(conn)),
                 asyncio.create_task(self._check_starts(conn.session))]
        failures = 0
        try:
            async for data in conn.ws:
                rx_ns = time.time_ns()
                try:
                    held = conn.session.receive(data, rx_ns)
                    if held is not None:
                        await self._publish_held(conn.session, held)
                except Exception:
                    self.internal_errors += 1
                    failures += 1
                    if failures == 1:    # the traceback once per session, then a count
                        self._log.exception('phone bridge: message from %s broke the bridge',
                                            conn.session.info.device)
                    conn.session.reply_error(codes.INTERNAL, INTERNAL_ERROR, None, rx_ns)
            return 'closed'
        except websockets.ConnectionClosed:
            return 'disconnected'
        finally:
            if failures > 1:
                self._log.error('phone bridge: %d more messages from %s broke the bridge '
                                '(traceback logged once above)', failures - 1,
                                conn.session.info.device)
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError, websockets.ConnectionClosed):
                    await task

    async def _publish_held(self, session: PhoneSession, held: HeldFrame) -> None:
        """Create the topics of a frame's new extras names off the loop, then publish it
        (this session's next message waits; the other sessions do not)."""
        await self._in_worker(self._sink.add_extras, session.info, held.names)
        session.publish(held)

    async def _check_starts(self, session: PhoneSession) -> None:
        while True:
            await asyncio.sleep(START_CHECK_INTERVAL_S)
            session.check_start(time.time_ns())

    def _end(self, conn: _Connection, reason: str) -> None:
        info = conn.session.info
        code = conn.ws.close_code
        if code not in (None, 1000, 1001) or reason == 'disconnected':
            reason = 'disconnected'
        conn.session.close(reason, time.time_ns())
        if conn.outbox.dropped:
            self._log.warning('phone %s did not read fast enough: %d messages to it were '
                              'dropped', info.device, conn.outbox.dropped)
        self._log.info('phone %s gone (close code %s)', info.device, code)

    async def _write(self, conn: _Connection) -> None:
        while True:
            data = await conn.outbox.queue.get()
            await conn.ws.send(data)

    async def _ping(self, conn: _Connection) -> None:
        start = time.monotonic()
        session = conn.session
        while True:
            now_ns = time.time_ns()
            if now_ns - session.last_pong_ns > self.settings.ping_timeout_s * 1e9:
                self._log.warning('phone %s answered no ping for %.1f s: closing',
                                  session.info.device, self.settings.ping_timeout_s)
                await conn.ws.close(codes.CLOSE_PING_TIMEOUT,
                                    f'no pong within {self.settings.ping_timeout_s:g} s')
                return
            session.ping(now_ns)
            burst = time.monotonic() - start < SYNC_BURST_S
            await asyncio.sleep(min(SYNC_BURST_INTERVAL_S, self.settings.ping_interval_s)
                                if burst else self.settings.ping_interval_s)


def _relay_ack(conn: _Connection, ack: EpisodeAck, data: bytes) -> None:
    """In the loop thread: tell the session of the writer's ack, and the phone unless the
    session keeps it back."""
    if conn.session.episode_acked(ack):
        conn.outbox.put(data)


def _address(ws: ServerConnection) -> str:
    """The peer's IP address (the port left out: one host, one budget); ``'(gone)'`` when
    the peer closed before it could be read."""
    peer = ws.remote_address
    if isinstance(peer, tuple) and peer:
        return str(peer[0])
    return '(gone)' if peer is None else str(peer)


def raise_fd_limit() -> int:
    """Raise the soft RLIMIT_NOFILE to the hard one where allowed; the soft limit now."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or hard > soft:
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
    return soft if soft != resource.RLIM_INFINITY else 1 << 20


def _open_fds() -> int:
    """File descriptors this process has open (0 where /proc is missing)."""
    try:
        return len(os.listdir('/proc/self/fd'))
    except OSError:
        return 0


def generate_token() -> str:
    """A random pairing token (URL-safe, 128 bits)."""
    return secrets.token_urlsafe(16)

