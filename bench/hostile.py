"""A hostile or careless network against a live bridge + writer, with a phone recording.

The phone bridge and the dataset writer run as separate processes under a ``Supervisor``
(as ``robopocket up`` starts them), so each one's RSS and log bytes can be read. For every
attack a legitimate phone (the reference client) records one 30 Hz take with 640×480 JPEG
images while the attacker (a child process, loopback only, bounded loops) runs for
``--seconds``; then the phone stops the take and the saved episode is read back from the
data root. Attacks:

- ``hello_bomb``: pre-auth hellos whose ``protocol`` is a msgpack array of nils, at the
  pre-auth size (64 KiB) and 128 times above it (8 MiB), 4 in parallel;
- ``huge_type``: first messages ``{'type': 'x' * 8 MiB}``;
- ``idle_ws``: 500 WebSocket connections that never send a hello (reopened when closed);
- ``silent_tcp``: 500 TCP connects that never start the WebSocket handshake;
- ``half_frames``: 40 connections that announce an 8 MiB frame and send 1 MiB of it;
- ``bad_tokens``: 32 parallel guessers of the pairing token;
- ``episode_flood``: one device sends 400 episode starts per second for 5 s;
- ``malformed``: an authenticated session sends 300 malformed messages per second;
- ``pool_fill``: 16 loopback addresses × 8 connections that never send a hello hold every
  open waiting place; meanwhile a stranger's hello (127.0.0.99) and a new session from the
  phone's own address (known: its hello passed) are tried and timed;
- ``fake_jpegs``: an authenticated session sends 3-byte, random-byte and HTML "JPEGs"
  (``FF D8 FF`` and then anything) at 60 frames per second: each must be refused
  ``bad_image``;
- ``device_churn``: 50 new device names × 32 extras names each, with the token (last: it
  fills the bridge's device names).

Per attack: the take's frames sent / saved and status, whether its session was closed, the
bridge's and the writer's RSS growth (peak during the attack against just before it), the
bytes the nodes logged (supervisor log files + ROS_LOG_DIR), what the attacker tried and
how much was refused, and how long after the attack a new phone waited for a session.
Goals (issue 11): every frame saved in a complete take, bridge RSS +150 MB at most, 20 MB of
log at most.

    .venv/bin/python bench/hostile.py [--seconds 12] [--attacks hello_bomb,bad_tokens,...]

Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import resource
import secrets
import shutil
import socket
import struct
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import msgpack  # noqa: E402
import websockets  # noqa: E402
from bridge_throughput import make_jpeg  # noqa: E402  (the same test image)
from websockets.asyncio.client import connect  # noqa: E402

from robopocket_ros.domain.camera import CameraModel  # noqa: E402
from robopocket_ros.phone import PhoneClient, PhoneClientError, connect_retrying  # noqa: E402
from robopocket_ros.protocol import Error, ProtocolError  # noqa: E402
from robopocket_ros.util.launcher import Supervisor, default_spec  # noqa: E402

TOKEN = os.environ.setdefault('BENCH_HOSTILE_TOKEN', 'bench-hostile-' + secrets.token_hex(8))
"""The pairing token (the attack processes inherit it)."""
CAMERA = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0, (0.0,) * 4)
LEGIT = 'pocket_legit'
FRAME_HZ = 30.0
RSS_GOAL_MB = 150.0
LOG_GOAL_MB = 20.0
PRE_AUTH_BYTES = 64 * 1024
BIG_BYTES = 8 * 1024 * 1024
ATTACKS = ('hello_bomb', 'huge_type', 'idle_ws', 'silent_tcp', 'half_frames', 'bad_tokens',
           'pool_fill', 'fake_jpegs', 'episode_flood', 'malformed', 'device_churn')
"""In this order: the churn fills the bridge's device names, so it goes last."""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


def rss_mb(pid: int) -> float:
    """VmRSS of a process in MB (0 once it is gone)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def tree_bytes(*dirs: Path) -> int:
    """Bytes of every file under ``dirs``."""
    return sum(p.stat().st_size for d in dirs if d.exists() for p in d.rglob('*') if p.is_file())


# ---- the system under attack --------------------------------------------------------------

class System:
    """Bridge + writer as child processes, their RSS and log bytes."""

    def __init__(self, tmp: Path, port: int) -> None:
        self.port = port
        self.url = f'ws://127.0.0.1:{port}/v1'
        self.data = tmp / 'data'
        self.log_dir = tmp / 'logs'
        self.ros_log_dir = tmp / 'ros_logs'
        env = dict(os.environ, ROS_LOG_DIR=str(self.ros_log_dir))
        self.supervisor = Supervisor([
            default_spec('phone_bridge', {'bridge.host': '127.0.0.1', 'bridge.port': str(port),
                                          'bridge.token': TOKEN}),
            default_spec('dataset_writer', {'data_root': str(self.data)}),
        ], env=env, log_dir=self.log_dir)

    def pid(self, name: str) -> int:
        return self.supervisor.processes[name].pid

    def rss(self) -> dict[str, float]:
        return {'bridge': rss_mb(self.pid('phone_bridge')),
                'writer': rss_mb(self.pid('dataset_writer'))}

    def log_bytes(self) -> int:
        return tree_bytes(self.log_dir, self.ros_log_dir)

    def alive(self) -> bool:
        return self.supervisor.first_exit() is None


class RssWatch:
    """Peak RSS of bridge and writer, sampled every 0.2 s in a thread."""

    def __init__(self, system: System) -> None:
        self._system = system
        self.peak = system.rss()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            for key, value in self._system.rss().items():
                self.peak[key] = max(self.peak[key], value)

    def close(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join(2)
        return self.peak


# ---- the legitimate phone -------------------------------------------------------------------

async def connect_phone(url: str, device: str, deadline_s: float = 60.0) -> PhoneClient:
    """A connected reference client, retrying while the bridge starts (or refuses)."""
    return await connect_retrying(lambda: PhoneClient(url, TOKEN, device, CAMERA), deadline_s)


async def start_take(phone: PhoneClient, task: str, tries: int = 20) -> tuple[str, int]:
    """Start an episode; retried while the writer cannot record yet (no ack, ``not_ready``
    or a rejection). Returns (episode id, starts sent)."""
    for attempt in range(1, tries + 1):
        episode = await phone.start_episode(task=task)
        try:
            async with asyncio.timeout(2.0):
                while True:
                    ack = await phone.episode_ack.get()
                    if ack.episode == episode and ack.action == 'start':
                        break
            if ack.status == 'recording':
                return episode, attempt
        except TimeoutError:
            pass
        while not phone.errors.empty():
            phone.errors.get_nowait()
        await asyncio.sleep(0.5)
    raise RuntimeError(f'the writer did not start a take in {tries} tries')


async def stream(phone: PhoneClient, jpeg: bytes, until: Callable[[], bool],
                 max_s: float, sent: list[int]) -> None:
    """Frames at 30 Hz with an image each until ``until()`` or ``max_s``; counts in sent[0]."""
    period = 1.0 / FRAME_HZ
    start = time.monotonic()
    k = 0
    while not until() and time.monotonic() - start < max_s and phone.connected:
        await asyncio.sleep(max(0.0, start + k * period - time.monotonic()))
        try:
            await phone.send_frame((0.001 * (k % 500), 1.2, -0.3, 0.0, 0.0, 0.0, 1.0),
                                   gripper_width=0.04, image=jpeg, features=100)
        except (websockets.ConnectionClosed, PhoneClientError):
            break
        sent[0] += 1
        k += 1


async def stop_take(phone: PhoneClient, episode: str, timeout_s: float = 30.0
                    ) -> dict[str, Any]:
    """Stop the take; the writer's ack (or why there was none)."""
    if not phone.connected:
        return {'ack': None, 'ack_s': None}
    t0 = time.monotonic()
    await phone.stop_episode(episode)
    try:
        async with asyncio.timeout(timeout_s):
            while True:
                ack = await phone.episode_ack.get()
                if ack.episode == episode and ack.action == 'stop':
                    return {'ack': {'status': ack.status, 'frames': ack.frames,
                                    'reason': ack.reason},
                            'ack_s': round(time.monotonic() - t0, 2)}
    except TimeoutError:
        return {'ack': None, 'ack_s': None}


def saved_take(data: Path, episode: str, device: str = LEGIT, wait_s: float = 10.0
               ) -> dict[str, Any]:
    """The saved episode read back: status, reason, frames (tcp_pose) and images, or where
    it was left."""
    from robopocket_ros.dataset import DataRoot, EpisodeReader
    from robopocket_ros.dataset.catalogue.index import EpisodeRecord

    root = DataRoot(data)
    deadline = time.monotonic() + wait_s
    while True:
        metas = [m for m in root.load_index() if m.client_episode == episode]
        if metas:
            record = EpisodeRecord(metas[-1], root.episodes_dir / metas[-1].episode_id)
            break
        if time.monotonic() > deadline:
            tail = episode[:8]
            left = [str(p.relative_to(data)) for p in data.rglob(f'*{tail}*')][:3]
            return {'status': 'missing', 'reason': f'not in the index (found: {left})',
                    'frames': 0, 'images': 0}
        time.sleep(0.25)
    with EpisodeReader(record) as reader:
        counts = {topic: n for topic, (_, n) in reader.topics().items()}
    return {'status': record.meta.status, 'reason': record.meta.reason,
            'frames': record.meta.frames,
            'images': sum(n for t, n in counts.items()
                          if t.startswith(f'/{device}/') and t.endswith('/compressed'))}


# ---- attacks (run in a child process) -------------------------------------------------------

@dataclass
class Tally:
    """What an attack tried and how it ended."""

    attempts: int = 0
    refused: int = 0
    outcomes: Counter[str] = field(default_factory=Counter)
    extra: dict[str, Any] = field(default_factory=dict)

    def note(self, outcome: str, refused: bool = True) -> None:
        self.outcomes[outcome] += 1
        self.refused += int(refused)


def _hello(**fields: Any) -> bytes:
    return bytes(msgpack.packb({'type': 'hello', 'protocol': 1, 'token': TOKEN,
                                'device': 'intruder', **fields}))


async def _first_message(url: str, data: bytes | str, tally: Tally,
                         local: str = '127.0.0.1') -> None:
    """Open a WebSocket (from the loopback address ``local``), send ``data`` as its first
    message, note how the server ended it."""
    tally.attempts += 1
    try:
        ws = await connect(url, max_size=None, open_timeout=10, close_timeout=2,
                           ping_interval=None, compression=None, local_addr=(local, 0))
    except (OSError, websockets.InvalidHandshake, TimeoutError) as exc:
        tally.note(f'connect failed: {type(exc).__name__}')
        return
    try:
        await ws.send(data)
        async with asyncio.timeout(10):
            await ws.recv()
        tally.note('answered', refused=False)
    except websockets.ConnectionClosed:
        tally.note(f'close {ws.close_code} {(ws.close_reason or "")[:40]}')
    except OSError as exc:
        tally.note(f'send failed: {type(exc).__name__}')
    except TimeoutError:
        tally.note('no answer in 10 s', refused=False)
    finally:
        await _quietly_close(ws)


async def _quietly_close(ws: Any) -> None:
    """Close a client connection the server may have dropped mid-send (websockets can then
    fail inside its own close: the attacker does not care)."""
    try:
        await asyncio.wait_for(ws.close(), 2)
    except Exception:
        with contextlib.suppress(Exception):
            ws.transport.abort()


async def _repeat(worker: Callable[[], Awaitable[None]], parallel: int, seconds: float) -> None:
    end = time.monotonic() + seconds

    async def loop() -> None:
        while time.monotonic() < end:
            await worker()
    await asyncio.gather(*(loop() for _ in range(parallel)))


async def hello_bomb(url: str, seconds: float, tally: Tally) -> None:
    at_limit = _hello(protocol=[None] * (PRE_AUTH_BYTES - 100))
    above = _hello(protocol=[None] * BIG_BYTES)
    tally.extra['sizes'] = [len(at_limit), len(above)]
    turn = [0]

    async def one() -> None:
        turn[0] += 1
        await _first_message(url, at_limit if turn[0] % 2 else above, tally)
    await _repeat(one, 4, seconds)


async def huge_type(url: str, seconds: float, tally: Tally) -> None:
    data = bytes(msgpack.packb({'type': 'x' * BIG_BYTES}))
    await _repeat(lambda: _first_message(url, data, tally), 4, seconds)


async def _hold(opener: Callable[[], Awaitable[Any]], is_closed: Callable[[Any], Awaitable[str]],
                count: int, seconds: float, tally: Tally) -> None:
    """Keep ``count`` connections open for ``seconds``, reopening those the server closes."""
    end = time.monotonic() + seconds
    held = [0]

    async def slot() -> None:
        while time.monotonic() < end:
            tally.attempts += 1
            try:
                conn = await asyncio.wait_for(opener(), max(0.1, end - time.monotonic()))
            except (OSError, websockets.InvalidHandshake, TimeoutError) as exc:
                tally.note(f'open failed: {type(exc).__name__}')
                await asyncio.sleep(0.2)
                continue
            held[0] += 1
            tally.extra['max_held'] = max(tally.extra.get('max_held', 0), held[0])
            try:
                outcome = await asyncio.wait_for(is_closed(conn), end - time.monotonic())
                tally.note(outcome)
            except TimeoutError:
                tally.note('held to the end', refused=False)
            finally:
                held[0] -= 1
                if isinstance(conn, _Raw):
                    conn.close()
                else:
                    await _quietly_close(conn)
            await asyncio.sleep(0.2)

    async def staggered(i: int) -> None:
        await asyncio.sleep(i * 0.002)
        await slot()
    await asyncio.gather(*(staggered(i) for i in range(count)))


async def idle_ws(url: str, seconds: float, tally: Tally) -> None:
    async def opener() -> Any:
        return await connect(url, open_timeout=10, close_timeout=1, ping_interval=None,
                             compression=None)

    async def closed(ws: Any) -> str:
        await ws.wait_closed()
        return f'close {ws.close_code}'
    await _hold(opener, closed, 500, seconds, tally)


class _Raw:
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    def close(self) -> None:
        self.writer.transport.abort()


async def silent_tcp(url: str, seconds: float, tally: Tally) -> None:
    port = int(url.split(':')[2].split('/')[0])

    async def opener() -> _Raw:
        return _Raw(*await asyncio.open_connection('127.0.0.1', port))

    async def closed(conn: _Raw) -> str:
        data = await conn.reader.read(65536)
        return 'closed by server' if not data else f'server sent {len(data)} bytes'
    await _hold(opener, closed, 500, seconds, tally)


async def half_frames(url: str, seconds: float, tally: Tally) -> None:
    # a masked binary frame announcing 8 MiB (mask key 0: the payload goes as it is)
    header = bytes([0x82, 0x80 | 127]) + struct.pack('!Q', BIG_BYTES) + bytes(4)
    part = bytes(1024 * 1024)

    async def opener() -> Any:
        ws = await connect(url, open_timeout=10, close_timeout=1, ping_interval=None,
                           compression=None)
        with contextlib.suppress(RuntimeError):   # already closed by the server (1013)
            ws.transport.write(header + part)
        return ws

    async def closed(ws: Any) -> str:
        await ws.wait_closed()
        return f'close {ws.close_code}'
    await _hold(opener, closed, 40, seconds, tally)


async def pool_fill(url: str, seconds: float, tally: Tally) -> None:
    addresses = [f'127.0.0.{2 + i}' for i in range(16)]
    turn = [0]

    async def opener() -> Any:
        turn[0] += 1
        return await connect(url, open_timeout=10, close_timeout=1, ping_interval=None,
                             compression=None, local_addr=(addresses[turn[0] % 16], 0))

    async def closed(ws: Any) -> str:
        await ws.wait_closed()
        return f'close {ws.close_code}'

    async def tries() -> None:
        await asyncio.sleep(min(3.0, seconds / 3))          # the pool is full by then
        stranger = Tally()
        await _first_message(url, _hello(), stranger, '127.0.0.99')
        tally.extra['stranger'] = dict(stranger.outcomes)
        t0 = time.monotonic()
        phone = PhoneClient(url, TOKEN, 'pocket_known', CAMERA)
        try:
            await phone.connect(timeout=10)
            tally.extra['known_session_s'] = round(time.monotonic() - t0, 3)
            await phone.close()
        except PhoneClientError as exc:
            tally.extra['known_session_s'] = f'refused {exc.code}'
    await asyncio.gather(_hold(opener, closed, 16 * 8, seconds, tally), tries())


async def fake_jpegs(url: str, seconds: float, tally: Tally) -> None:
    phone = await _session(url, 'faker', tally)
    if phone is None:
        return
    fakes = [b'\xff\xd8\xff', b'\xff\xd8\xff' + secrets.token_bytes(50_000),
             b'\xff\xd8\xff<html><body>not a picture</body></html>\xff\xd9']
    end, sent = time.monotonic() + seconds, 0
    try:
        while time.monotonic() < end and phone.connected:
            await phone.send_frame((0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
                                   image=fakes[sent % len(fakes)])
            sent += 1
            await asyncio.sleep(1 / 60)
        await asyncio.sleep(0.5)
        _errors(phone, tally)
    finally:
        await phone.close()
    tally.extra['fake_frames'] = sent


async def bad_tokens(url: str, seconds: float, tally: Tally) -> None:
    async def one() -> None:
        await _first_message(url, _hello(token=secrets.token_hex(8)), tally)
    await _repeat(one, 32, seconds)
    tally.extra['tokens_compared'] = sum(n for k, n in tally.outcomes.items()
                                         if k.endswith(' bad token'))


async def _session(url: str, device: str, tally: Tally) -> PhoneClient | None:
    tally.attempts += 1
    phone = PhoneClient(url, TOKEN, device, CAMERA)
    try:
        await phone.connect(timeout=10)
    except PhoneClientError as exc:
        tally.note(f'session refused: {exc.code}')
        return None
    except websockets.ConnectionClosed as exc:  # the client lets this one through
        tally.note(f'session refused: {exc.rcvd.code if exc.rcvd else None} (raw)')
        return None
    tally.note('session', refused=False)
    return phone


def _errors(phone: PhoneClient, tally: Tally) -> None:
    while not phone.errors.empty():
        error: Error = phone.errors.get_nowait()
        tally.outcomes[f'error {error.code}'] += 1


async def device_churn(url: str, seconds: float, tally: Tally) -> None:
    end = time.monotonic() + seconds
    names = [f'churn_{d:02d}' for d in range(50)]
    sem = asyncio.Semaphore(6)   # under the 8 connections per address waiting for hello
    frames = [0]

    async def one(d: int, device: str) -> None:
        async with sem:
            phone = await _session(url, device, tally)
            if phone is None:
                return
            try:
                for i in range(5):
                    await phone.send_frame((0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
                                           extras={f'x{d}_{k}': [float(i)] for k in range(32)})
                    frames[0] += 1
                    await asyncio.sleep(0.02)
                await asyncio.sleep(0.2)
                _errors(phone, tally)
            finally:
                await phone.close()
    t0 = time.monotonic()
    await asyncio.gather(*(one(d, n) for d, n in enumerate(names)))
    tally.extra.update(devices=len(names), extras_per_device=32, frames=frames[0],
                       churn_s=round(time.monotonic() - t0, 2))
    await asyncio.sleep(max(0.0, end - time.monotonic()))


async def episode_flood(url: str, seconds: float, tally: Tally) -> None:
    phone = await _session(url, 'flooder', tally)
    if phone is None:
        return
    starts = 0
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < min(5.0, seconds) and phone.connected:
            await asyncio.sleep(max(0.0, t0 + starts / 400 - time.monotonic()))
            try:
                await phone.start_episode(task='flood')
            except websockets.ConnectionClosed:
                break
            starts += 1
        await asyncio.sleep(2.0)
        acks: Counter[str] = Counter()
        while not phone.episode_ack.empty():
            acks[phone.episode_ack.get_nowait().status] += 1
        _errors(phone, tally)
        tally.extra.update(starts=starts, acks=dict(acks), closed=not phone.connected)
        tally.attempts += starts
        tally.refused += starts - acks.get('recording', 0)
    finally:
        await phone.close()
    await asyncio.sleep(max(0.0, t0 + seconds - time.monotonic()))


def _malformed(rng: random.Random, k: int) -> bytes | str:
    kinds: list[Callable[[], bytes | str]] = [
        lambda: rng.randbytes(rng.randrange(1, 200)),
        lambda: bytes(msgpack.packb(rng.randrange(1 << 30))),
        lambda: bytes(msgpack.packb({'type': 'x' * rng.randrange(1, 5000)})),
        lambda: bytes(msgpack.packb({'type': 'frame', 'seq': 'one'})),
        lambda: bytes(msgpack.packb({'type': 'frame', 'seq': k, 'stamp_ns': time.time_ns(),
                                     'camera_pose': [float('nan')] * 7, 'tracking': 'normal',
                                     'features': 1, 'gripper_width': 0.0})),
        lambda: bytes(msgpack.packb({'type': 'intervene', 7: 'x'})),
        lambda: bytes(msgpack.packb({'type': 'episode', 'action': 'start',
                                     'episode': 'bad\nid'})),
        lambda: bytes(msgpack.packb({'type': 'pong', 'id': -1})),
        lambda: 'a text frame',
        lambda: bytes(msgpack.packb({'type': 'intervene', 'nest': [[[[[[[[[[0]]]]]]]]]]})),
    ]
    return kinds[k % len(kinds)]()


async def malformed(url: str, seconds: float, tally: Tally) -> None:
    phone = await _session(url, 'spammer', tally)
    if phone is None:
        return
    rng = random.Random(11)
    sent = 0
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < seconds and phone.connected:
            await asyncio.sleep(max(0.0, t0 + sent / 300 - time.monotonic()))
            try:
                await phone.send_raw(_malformed(rng, sent))
            except websockets.ConnectionClosed:
                break
            sent += 1
        await asyncio.sleep(0.5)
        _errors(phone, tally)
        tally.extra.update(sent=sent, closed=not phone.connected, close_code=phone.close_code,
                           bad_replies=phone.bad_messages)
        tally.attempts += sent
        tally.refused += sent          # none is valid; error replies are capped per second
        tally.extra['error_replies'] = sum(n for k, n in tally.outcomes.items()
                                           if k.startswith('error '))
    finally:
        await phone.close()


def run_attack(name: str, url: str, seconds: float) -> dict[str, Any]:
    _soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    tally = Tally()
    t0 = time.monotonic()
    attack = globals()[name]
    try:
        asyncio.run(asyncio.wait_for(attack(url, seconds, tally), seconds + 60))
    except (TimeoutError, ProtocolError, OSError) as exc:
        tally.extra['ended_by'] = f'{type(exc).__name__}: {exc}'[:200]
    took = time.monotonic() - t0
    return {'attempts': tally.attempts, 'refused': tally.refused, 'seconds': round(took, 1),
            'attempts_per_s': round(tally.attempts / took, 1),
            'outcomes': dict(tally.outcomes.most_common(8)), **tally.extra}


# ---- the parent -----------------------------------------------------------------------------

async def probe(url: str, device: str, deadline_s: float = 30.0) -> float | None:
    """Seconds until a new phone (a device name not seen before) gets a session after the
    attack (None: not within the deadline): how long the attack locks out new phones."""
    t0 = time.monotonic()
    try:
        phone = await connect_phone(url, device, deadline_s)
    except PhoneClientError:
        return None
    took = time.monotonic() - t0
    await phone.close()
    return round(took, 2)


async def attack_with_take(system: System, phone: PhoneClient, jpeg: bytes, name: str,
                           seconds: float) -> tuple[PhoneClient, dict[str, Any]]:
    """One attack while the phone records a take; the figures of both."""
    if not phone.connected:
        phone = await connect_phone(system.url, LEGIT)
    episode, starts = await start_take(phone, f'hostile-{name}')
    rss0, log0 = system.rss(), system.log_bytes()
    watch = RssWatch(system)
    child = await asyncio.create_subprocess_exec(
        sys.executable, __file__, '--role', 'attack', '--attack', name, '--url', system.url,
        '--seconds', str(seconds), stdout=asyncio.subprocess.PIPE, env=dict(os.environ))
    sent = [0]
    streamer = asyncio.create_task(stream(phone, jpeg, lambda: child.returncode is not None,
                                          seconds + 90, sent))
    out, _ = await child.communicate()
    await asyncio.sleep(1.0)          # frames after the attack ended belong to the take too
    streamer.cancel()
    try:
        await streamer
    except asyncio.CancelledError:
        pass
    closed = not phone.connected
    close = (phone.close_code, phone.close_reason[:60]) if closed else None
    stopped = await stop_take(phone, episode)
    peak = watch.close()
    new_phone_s = await probe(system.url, f'probe_{name}')
    saved = saved_take(system.data, episode)
    await asyncio.sleep(1.0)
    rss1, log1 = system.rss(), system.log_bytes()
    lines = [line for line in out.decode().splitlines() if line.startswith('{')]
    attacker = json.loads(lines[-1]) if lines else {'error': out.decode()[-300:]}
    result = {
        'sent': sent[0], 'saved': saved['frames'], 'images_saved': saved['images'],
        'status': saved['status'], 'reason': saved['reason'][:120], 'starts': starts,
        'ack': stopped['ack'], 'ack_s': stopped['ack_s'], 'session_closed': closed,
        'close': close,
        'bridge_rss_mb': round(rss0['bridge'], 1),
        'bridge_growth_mb': round(peak['bridge'] - rss0['bridge'], 1),
        'bridge_after_mb': round(rss1['bridge'] - rss0['bridge'], 1),
        'writer_rss_mb': round(rss0['writer'], 1),
        'writer_growth_mb': round(peak['writer'] - rss0['writer'], 1),
        'writer_after_mb': round(rss1['writer'] - rss0['writer'], 1),
        'log_mb': round((log1 - log0) / 1e6, 3), 'nodes_alive': system.alive(),
        'new_phone_s': new_phone_s,
        'attacker': attacker,
    }
    result['goals'] = {
        'every_frame_saved': saved['status'] == 'complete' and saved['frames'] == sent[0]
        and not closed,
        'bridge_rss': result['bridge_growth_mb'] <= RSS_GOAL_MB,
        'log': result['log_mb'] <= LOG_GOAL_MB,
    }
    return phone, result


def met(ok: bool) -> str:
    return 'met' if ok else 'MISSED'


def print_table(results: dict[str, dict[str, Any]]) -> None:
    head = (f'{"attack":14s} {"sent":>5s} {"saved":>5s} {"status":10s} {"closed":6s} '
            f'{"bridge+MB":>9s} {"writer+MB":>9s} {"log MB":>7s} {"tries/s":>8s} '
            f'{"refused":>11s} {"new phone s":>11s}  goals (frames / rss / log)')
    print(head)
    for name, r in results.items():
        a = r['attacker']
        g = r['goals']
        print(f'{name:14s} {r["sent"]:5d} {r["saved"]:5d} {r["status"]:10s} '
              f'{"yes" if r["session_closed"] else "no":6s} {r["bridge_growth_mb"]:9.1f} '
              f'{r["writer_growth_mb"]:9.1f} {r["log_mb"]:7.2f} '
              f'{a.get("attempts_per_s", 0):8.1f} '
              f'{a.get("refused", 0):5d}/{a.get("attempts", 0):<5d} '
              f'{"never" if r["new_phone_s"] is None else r["new_phone_s"]:>11} '
              f'{met(g["every_frame_saved"])} / {met(g["bridge_rss"])} / {met(g["log"])}')
    for name, r in results.items():
        notes = []
        if r['reason']:
            notes.append(f'reason: {r["reason"]}')
        if r['close']:
            notes.append(f'closed: {r["close"]}')
        if r['ack'] is None:
            notes.append('no stop ack within 30 s')
        outcomes = r['attacker'].get('outcomes', {})
        notes += [f'{k}: {r["attacker"][k]}' for k in ('stranger', 'known_session_s',
                                                        'fake_frames') if k in r['attacker']]
        print(f'  {name}: outcomes {outcomes}' + ('; ' + '; '.join(notes) if notes else ''))


async def run_all(system: System, attacks: list[str], seconds: float
                  ) -> tuple[dict[str, Any], dict[str, float]]:
    jpeg = make_jpeg()
    phone = await connect_phone(system.url, LEGIT, 90.0)
    start_rss = system.rss()
    results: dict[str, Any] = {}
    try:
        for name in attacks:
            phone, results[name] = await attack_with_take(system, phone, jpeg, name, seconds)
            print(f'{name}: sent {results[name]["sent"]} saved {results[name]["saved"]} '
                  f'{results[name]["status"]} bridge +{results[name]["bridge_growth_mb"]} MB',
                  flush=True)
            if not system.alive():
                print(f'a node exited: {system.supervisor.first_exit()}')
                break
    finally:
        await phone.close()
    return results, start_rss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--seconds', type=float, default=12.0, help='each attack (s)')
    parser.add_argument('--attacks', default=','.join(ATTACKS))
    parser.add_argument('--keep', action='store_true', help='keep the data and logs')
    parser.add_argument('--role', default='parent', help=argparse.SUPPRESS)
    parser.add_argument('--attack', help=argparse.SUPPRESS)
    parser.add_argument('--url', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == 'attack':
        print(json.dumps(run_attack(args.attack, args.url, args.seconds)))
        return
    attacks = [a for a in args.attacks.split(',') if a]
    unknown = set(attacks) - set(ATTACKS)
    if unknown:
        parser.error(f'unknown attacks {sorted(unknown)}; known: {", ".join(ATTACKS)}')
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + secrets.randbelow(100)))
    tmp = Path(tempfile.mkdtemp(prefix='bench-hostile-'))
    system = System(tmp, free_port())
    system.supervisor.start()
    t0 = time.monotonic()
    try:
        results, start_rss = asyncio.run(run_all(system, attacks, args.seconds))
        end_rss, logs = system.rss(), system.log_bytes()
    finally:
        codes = system.supervisor.stop()
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    print()
    print(f'{len(results)} attacks × {args.seconds:.0f} s, each against a 30 Hz take with '
          f'{LEGIT}; goals: every frame saved in a complete take, bridge RSS +{RSS_GOAL_MB:.0f}'
          f' MB at most, {LOG_GOAL_MB:.0f} MB of log at most')
    print_table(results)
    all_met = all(all(r['goals'].values()) for r in results.values())
    print(f'bridge RSS {start_rss["bridge"]:.0f} → {end_rss["bridge"]:.0f} MB, writer '
          f'{start_rss["writer"]:.0f} → {end_rss["writer"]:.0f} MB; nodes logged '
          f'{logs / 1e6:.2f} MB in all; exit codes {codes}; {time.monotonic() - t0:.0f} s; '
          f'data {"in " + str(tmp) if args.keep else "removed"}')
    print(f'all goals met: {all_met}')
    print(json.dumps({
        'bench': 'hostile', 'seconds_per_attack': args.seconds, 'attacks': results,
        'bridge_rss_start_mb': round(start_rss['bridge'], 1),
        'bridge_rss_end_mb': round(end_rss['bridge'], 1),
        'writer_rss_start_mb': round(start_rss['writer'], 1),
        'writer_rss_end_mb': round(end_rss['writer'], 1),
        'log_mb_total': round(logs / 1e6, 3), 'exit_codes': codes,
        'goals': {'rss_mb': RSS_GOAL_MB, 'log_mb': LOG_GOAL_MB}, 'all_met': all_met,
    }))


if __name__ == '__main__':
    main()
