"""An asyncio phone: hello, automatic pongs, frames, episodes, and the server's messages.

This is the reference for the app team and the phone that the simulator, the tests and the
benchmarks use. ``clock_offset_ns`` shifts the phone's clock (system time + offset) and
``link_delay`` delays each ping's arrival and its pong's departure, to simulate a phone on
a jittery Wi-Fi link.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
import time
import uuid
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any

import websockets
from websockets.asyncio.client import ClientConnection, connect

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import Arm, EpisodeKind, Outcome
from robopocket_ros.phone.errors import PhoneClientError
from robopocket_ros.protocol import (
    PROTOCOL_VERSION,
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
    ProtocolError,
    Replay,
    RobotBase,
    ServerMessage,
    Welcome,
    decode_server,
    encode,
)
from robopocket_ros.protocol import errors as codes

LOG = logging.getLogger(__name__)
IDENTITY_POSE: Pose7 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)

Callback = Callable[[Any], None]
START_TRIES = 5
"""Starts sent by ``start_episode(retry_until_recording=True)`` before it gives up."""
START_ACK_WAIT_S = 35.0
"""How long one try waits for the writer's ack or the bridge's ``not_ready``: the bridge
answers within its ``start_ack_timeout_s`` (2 s) when no writer is there for the device,
within its ``start_ack_patience_s`` (30 s) when a slow one is."""


class PhoneClient:
    """One phone session. Use ``async with PhoneClient(...) as phone:`` or connect/close."""

    def __init__(self, url: str, token: str, device: str, camera: CameraModel,
                 tcp_in_camera: Pose7 = IDENTITY_POSE, *, rig: str = '', arm: Arm = 'single',
                 user: str = '', want_samples: bool = False, clock_offset_ns: int = 0,
                 link_delay: Callable[[], float] | None = None,
                 ssl_context: ssl.SSLContext | None = None,
                 max_message_bytes: int = 8 * 1024 * 1024) -> None:
        """``want_samples`` asks the bridge for every sampled plan of each foresight
        (``Foresight.samples``); spread and gripper disagreement come either way."""
        self.url = url
        self.hello = Hello(protocol=PROTOCOL_VERSION, token=token, device=device, camera=camera,
                           tcp_in_camera=tcp_in_camera, rig=rig, arm=arm, user=user,
                           want_samples=want_samples)
        self.clock_offset_ns = clock_offset_ns
        self.link_delay = link_delay
        self.answer_pings = True
        """Set False to play a phone that stopped answering (the server times it out)."""
        self._ssl = ssl_context
        self._max_bytes = max_message_bytes
        self._ws: ClientConnection | None = None
        self._reader: asyncio.Task[None] | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._first_pong = asyncio.Event()
        self._callbacks: dict[str, list[Callback]] = {}
        self.welcome: Welcome | None = None
        self.seq = 0
        self.pongs_sent = 0
        self.close_code: int | None = None
        self.close_reason = ''
        self.foresight: asyncio.Queue[Foresight] = asyncio.Queue()
        self.feedback: asyncio.Queue[Feedback] = asyncio.Queue()
        self.episode_ack: asyncio.Queue[EpisodeAck] = asyncio.Queue()
        self.replay: asyncio.Queue[Replay] = asyncio.Queue()
        self.model: asyncio.Queue[Model] = asyncio.Queue()
        self.errors: asyncio.Queue[Error] = asyncio.Queue()
        self.bad_messages = 0
        """Server messages that failed to decode (logged and ignored)."""
        self.model_version: str | None = None
        self.recording: str | None = None
        """The episode the dataset writer records for this device, by its acks: set by a
        ``recording`` ack (also of a rig take the other arm's phone started), cleared by
        the take's ``saved``, ``discarded`` or ``rejected`` ack."""
        self._start_waiters: dict[str, asyncio.Future[EpisodeAck | Error]] = {}

    # ---- the phone's clock -------------------------------------------------------------

    def now_ns(self) -> int:
        """The phone's clock: system time shifted by ``clock_offset_ns``."""
        return time.time_ns() + self.clock_offset_ns

    # ---- connection --------------------------------------------------------------------

    async def connect(self, timeout: float = 5.0) -> Welcome:
        """Send hello; return the welcome once the first ping has been answered.

        Raises PhoneClientError with the close code when the server refuses the hello.
        """
        try:
            self._ws = await connect(self.url, max_size=self._max_bytes, ssl=self._ssl,
                                     ping_interval=None, close_timeout=1.0,
                                     open_timeout=timeout, compression=None)
        except (OSError, websockets.InvalidHandshake, TimeoutError) as exc:
            raise PhoneClientError(f'cannot connect to {self.url}: {exc}') from exc
        try:
            await self._ws.send(encode(self.hello))
            async with asyncio.timeout(timeout):
                first = await self._ws.recv()
        except websockets.ConnectionClosed as exc:
            self._note_close(exc)
            raise PhoneClientError(f'server closed the session: {self.close_code} '
                                   f'{self.close_reason}', self.close_code) from exc
        except TimeoutError as exc:
            raise PhoneClientError('no welcome within the timeout') from exc
        message = decode_server(first if isinstance(first, bytes) else first.encode())
        if not isinstance(message, Welcome):
            raise PhoneClientError(f'expected welcome, got {message.type}')
        self.welcome = message
        self.model_version = message.model_version
        self._reader = asyncio.create_task(self._read())
        try:
            async with asyncio.timeout(timeout):
                await self._first_pong.wait()
        except TimeoutError as exc:
            raise PhoneClientError('the server sent no ping within the timeout') from exc
        return message

    def abort(self) -> None:
        """Drop the TCP connection without a close handshake (a phone that vanished)."""
        if self._ws is not None:
            self._ws.transport.abort()

    async def close(self) -> None:
        """Close the session normally (code 1000)."""
        if self._ws is not None:
            await self._ws.close()
        if self._reader is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
        for task in list(self._tasks):
            task.cancel()

    async def wait_closed(self, timeout: float = 10.0) -> int | None:
        """Wait until the server ends the session; return its close code."""
        if self._reader is not None:
            async with asyncio.timeout(timeout):
                await self._reader
        return self.close_code

    async def __aenter__(self) -> PhoneClient:
        await self.connect()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None:
        await self.close()

    @property
    def connected(self) -> bool:
        """Whether the session is open."""
        return self._reader is not None and not self._reader.done()

    # ---- sending -----------------------------------------------------------------------

    async def send(self, message: Message) -> None:
        """Send one message."""
        await self.send_raw(encode(message))

    async def send_raw(self, data: bytes | str) -> None:
        """Send bytes as they are (a binary frame; a str goes as a text frame)."""
        if self._ws is None:
            raise PhoneClientError('not connected')
        await self._ws.send(data)

    async def send_frame(self, camera_pose: Pose7, *, gripper_width: float = 0.0,
                         image: bytes | None = None, tracking: str = 'normal',
                         features: int = 0, extras: dict[str, list[float]] | None = None,
                         stamp_ns: int | None = None, seq: int | None = None) -> Frame:
        """Send a frame (seq counts up from 1 by default; stamp defaults to now)."""
        if seq is None:
            self.seq += 1
            seq = self.seq
        frame = Frame(seq=seq, stamp_ns=self.now_ns() if stamp_ns is None else stamp_ns,
                      camera_pose=camera_pose, tracking=tracking, features=features,
                      gripper_width=gripper_width, image=image,
                      extras={k: tuple(v) for k, v in (extras or {}).items()})
        await self.send(frame)
        return frame

    async def start_episode(self, kind: EpisodeKind = 'demo', task: str = '', scene: str = '',
                            episode: str | None = None, *, retry_until_recording: bool = False,
                            tries: int = START_TRIES) -> str:
        """Start recording; returns the episode id (a new uuid unless given).

        With ``retry_until_recording`` it returns only once the dataset writer answered
        ``recording``, sending the start again (up to ``tries`` times) when the bridge says
        ``not_ready`` (no writer acknowledged it yet, e.g. right after connecting). Raises
        :class:`PhoneClientError` when the writer rejects it or never records it.
        """
        episode = episode or uuid.uuid4().hex
        if not retry_until_recording:
            await self._send_start(episode, kind, task, scene)
            return episode
        for _ in range(tries):
            answer = self._start_waiters[episode] = asyncio.get_running_loop().create_future()
            try:
                await self._send_start(episode, kind, task, scene)
                async with asyncio.timeout(START_ACK_WAIT_S):
                    outcome = await answer
            except TimeoutError as exc:
                raise PhoneClientError(f'neither an episode_ack nor not_ready for the start of '
                                       f'{episode} within {START_ACK_WAIT_S:g} s') from exc
            finally:
                self._start_waiters.pop(episode, None)
            if isinstance(outcome, EpisodeAck):
                if outcome.status == 'recording':
                    return episode
                raise PhoneClientError(f'the dataset writer refused episode {episode}: '
                                       f'{outcome.status} {outcome.reason}')
            LOG.info('start of %s not recorded (%s): sending it again', episode,
                     outcome.message)
        raise PhoneClientError(f'no dataset writer recorded episode {episode} in {tries} '
                               'tries: is the dataset writer running?')

    async def _send_start(self, episode: str, kind: EpisodeKind, task: str, scene: str
                          ) -> None:
        await self.send(Episode(action='start', episode=episode, kind=kind, task=task,
                                scene=scene, stamp_ns=self.now_ns()))

    async def stop_episode(self, episode: str, kind: EpisodeKind = 'demo', *,
                           outcome: Outcome | None = None, tags: Sequence[str] = ()) -> None:
        """Stop recording and ask the server to save, optionally labelled with how the take
        ended and tags (the bridge refuses bad labels with an ``error``)."""
        await self.send(Episode(action='stop', episode=episode, kind=kind,
                                stamp_ns=self.now_ns(), outcome=outcome, tags=tuple(tags)))

    async def discard_episode(self, episode: str, kind: EpisodeKind = 'demo') -> None:
        """Stop recording and throw the take away."""
        await self.send(Episode(action='discard', episode=episode, kind=kind,
                                stamp_ns=self.now_ns()))

    async def intervene(self) -> None:
        """The physical button: ask for a new foresight now."""
        await self.send(Intervene(stamp_ns=self.now_ns()))

    async def send_robot_base(self, pose: Pose7) -> None:
        """Where the user placed the virtual robot (ARKit world)."""
        await self.send(RobotBase(pose=pose, stamp_ns=self.now_ns()))

    # ---- receiving ---------------------------------------------------------------------

    def on(self, message_type: str, callback: Callback) -> None:
        """Call ``callback(message)`` for every server message of that type (in the loop)."""
        self._callbacks.setdefault(message_type, []).append(callback)

    async def _read(self) -> None:
        assert self._ws is not None
        try:
            async for data in self._ws:
                rx_ns = self.now_ns()
                if isinstance(data, str):
                    LOG.warning('server sent a text frame; ignored')
                    continue
                try:
                    message = decode_server(data)
                except ProtocolError as exc:
                    self.bad_messages += 1
                    LOG.warning('bad server message: %s', exc)
                    continue
                if isinstance(message, Ping):
                    if self.answer_pings:
                        self._answer(message, rx_ns)
                else:
                    self._dispatch(message)
        except websockets.ConnectionClosed as exc:
            self._note_close(exc)
        else:
            self._note_close(None)

    def _answer(self, ping: Ping, rx_ns: int) -> None:
        if self.link_delay is None:
            self._spawn(self._pong(ping, rx_ns, 0.0))
        else:
            self._spawn(self._delayed_pong(ping))

    async def _delayed_pong(self, ping: Ping) -> None:
        assert self.link_delay is not None
        await asyncio.sleep(self.link_delay())      # the ping's trip to the phone
        await self._pong(ping, self.now_ns(), self.link_delay())

    async def _pong(self, ping: Ping, rx_ns: int, up_delay_s: float) -> None:
        pong = Pong(id=ping.id, server_ns=ping.server_ns, client_rx_ns=rx_ns,
                    client_tx_ns=self.now_ns())
        if up_delay_s > 0:
            await asyncio.sleep(up_delay_s)         # the pong's trip back
        with contextlib.suppress(websockets.ConnectionClosed):
            await self.send(pong)
            self.pongs_sent += 1
            self._first_pong.set()

    def _spawn(self, coro: Any) -> None:
        task = asyncio.create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _dispatch(self, message: ServerMessage) -> None:
        queues: dict[str, asyncio.Queue[Any]] = {
            'foresight': self.foresight, 'feedback': self.feedback,
            'episode_ack': self.episode_ack, 'replay': self.replay, 'model': self.model,
            'error': self.errors,
        }
        if isinstance(message, Model):
            self.model_version = message.version
        if isinstance(message, EpisodeAck):
            if message.status == 'recording':
                self.recording = message.episode
            elif message.episode == self.recording:
                self.recording = None
        self._answer_start(message)
        queue = queues.get(message.type)
        if queue is not None:
            queue.put_nowait(message)
        for callback in self._callbacks.get(message.type, ()):
            callback(message)

    def _answer_start(self, message: ServerMessage) -> None:
        """Hand the writer's answer to a start (or the bridge's not_ready) to its waiter."""
        if isinstance(message, EpisodeAck) and message.action == 'start':
            episode: str | None = message.episode
        elif isinstance(message, Error) and message.code == codes.NOT_READY:
            episode = next((e for e in self._start_waiters
                            if f'episode {e} ' in message.message), None)
        else:
            return
        answer = self._start_waiters.get(episode) if episode is not None else None
        if answer is not None and not answer.done():
            answer.set_result(message)

    def _note_close(self, exc: websockets.ConnectionClosed | None) -> None:
        if exc is not None and exc.rcvd is not None:
            self.close_code = exc.rcvd.code
            self.close_reason = exc.rcvd.reason
        elif self._ws is not None and self._ws.close_code is not None:
            self.close_code = self._ws.close_code
            self.close_reason = self._ws.close_reason or ''


async def connect_retrying(make: Callable[[], PhoneClient], deadline_s: float = 60.0,
                           retry_s: float = 0.5) -> PhoneClient:
    """A connected client from ``make()``, trying again every ``retry_s`` while the bridge
    is not up yet or refuses (a new client per try); the last refusal is raised after
    ``deadline_s``."""
    deadline = time.monotonic() + deadline_s
    while True:
        client = make()
        try:
            await client.connect()
            return client
        except PhoneClientError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(retry_s)
