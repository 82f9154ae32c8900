"""What an unauthenticated or careless peer can cost the bridge (docs/security.md): bounded
work before the hello passes, a budget of waiting connections and bad tokens, clipped log
lines, and a recording phone that keeps streaming through all of it."""

from __future__ import annotations

import asyncio
import logging
import threading
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from bridge_rig import JPEG, TOKEN, Collector, phone, running_bridge
from conftest import free_port, wait_until
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import String
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed
from writer_rig import writer_node

from robopocket_ros.bridge import BridgeSettings, PhoneBridgeServer
from robopocket_ros.bridge.gate import (
    BAD_TOKENS_PER_IP,
    MAX_CLOSE_REASON,
    MAX_UNAUTHENTICATED,
    MAX_UNAUTHENTICATED_PER_IP,
    HelloGate,
)
from robopocket_ros.bridge.server import PRE_AUTH_MAX_BYTES
from robopocket_ros.bridge.session import MAX_EXTRAS_NAMES, STARTS_PER_S
from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.msg_adapters.events import event_from_msg
from robopocket_ros.phone import PhoneClientError
from robopocket_ros.protocol import errors as codes
from robopocket_ros.protocol.errors import MAX_REASON_CHARS

CAMERA_POSE = (0.3, 1.2, -0.4, 0.0, 0.0, 0.0, 1.0)


@pytest.fixture
def port() -> int:
    return free_port()


def _hello(**fields: object) -> bytes:
    return bytes(msgpack.packb({'type': 'hello', 'protocol': 1, 'token': TOKEN,
                                'device': 'intruder', **fields}))


async def _close_code_of(port: int, data: bytes, local: str = '127.0.0.1'
                         ) -> tuple[int | None, str]:
    """Send one message as the first of a connection (from the loopback address
    ``local``); the close code and reason it gets (None: still open, it was answered)."""
    async with connect(f'ws://127.0.0.1:{port}/v1', max_size=None,
                       local_addr=(local, 0)) as ws:
        try:
            await ws.send(data)
            await asyncio.wait_for(ws.recv(), 10)
        except ConnectionClosed:
            pass
        return ws.close_code, ws.close_reason or ''


def test_a_hello_bomb_is_refused_and_the_recording_phone_streams_on(ros_context, executor,
                                                                     port, caplog):
    """A hello whose ``protocol`` is 60,000 nils (under the pre-auth size) and one four times
    the pre-auth size are refused, with short log lines, while a phone in session keeps
    publishing frames."""
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port):
        async def go() -> tuple[tuple[int | None, str], tuple[int | None, str], bool]:
            async with phone(port) as p:
                nils = await _close_code_of(port, _hello(protocol=[None] * 60_000))
                huge = await _close_code_of(
                    port, _hello(protocol=[None] * (4 * PRE_AUTH_MAX_BYTES)))
                for k in range(5):
                    await p.send_frame(CAMERA_POSE, image=JPEG)
                    await asyncio.sleep(0.02 * k)
                await asyncio.to_thread(wait_until, lambda: len(poses) >= 5, 10.0,
                                        'the phone frames after the attack')
                return nils, huge, p.connected
        nils, huge, alive = asyncio.run(go())
    assert nils[0] == codes.CLOSE_BAD_HELLO and 'not a msgpack message' in nils[1]
    assert huge[0] == codes.CLOSE_TOO_BIG
    assert alive
    assert max(len(r.getMessage()) for r in caplog.records) < 2 * MAX_REASON_CHARS + 200


def test_a_long_type_string_is_clipped_in_the_close_reason_and_the_log(ros_context, executor,
                                                                        port, caplog):
    caplog.set_level(logging.INFO)
    with running_bridge(ros_context, executor, port):
        code, reason = asyncio.run(_close_code_of(port, msgpack.packb({'type': 'x' * 1000})))
    assert code == codes.CLOSE_BAD_HELLO
    assert len(reason.encode()) <= MAX_CLOSE_REASON + 30 and 'characters)' in reason
    refused = [r.getMessage() for r in caplog.records if 'refused' in r.getMessage()]
    assert refused and all(len(line) < MAX_CLOSE_REASON + 100 for line in refused)


def test_a_session_message_may_be_larger_than_the_pre_auth_limit(ros_context, executor, port):
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    noise = np.random.default_rng(0).integers(0, 256, (256, 512, 3), dtype=np.uint8)
    big = encode_jpeg(noise, quality=95)                 # a real JPEG, larger than the limit
    assert len(big) > 2 * PRE_AUTH_MAX_BYTES
    with running_bridge(ros_context, executor, port):
        async def go() -> bool:
            async with phone(port) as p:
                await p.send_frame(CAMERA_POSE, image=big)
                await asyncio.to_thread(wait_until, lambda: poses, 10.0, 'the big frame')
                return p.connected
        assert asyncio.run(go())


def test_connections_waiting_for_their_hello_are_capped_per_address(ros_context, executor,
                                                                     port):
    with running_bridge(ros_context, executor, port):
        async def go() -> tuple[int | None, str]:
            idle: list[ClientConnection] = []
            try:
                for _ in range(MAX_UNAUTHENTICATED_PER_IP):
                    idle.append(await connect(f'ws://127.0.0.1:{port}/v1'))
                await asyncio.sleep(0.2)
                one_more = await _close_code_of(port, _hello())
            finally:
                for ws in idle:
                    await ws.close()
            await asyncio.sleep(0.2)
            async with phone(port) as p:       # the budget is back once they are gone
                assert p.connected
            return one_more
        code, reason = asyncio.run(go())
    assert code == codes.CLOSE_TRY_AGAIN and 'try again later' in reason


def test_strangers_filling_the_waiting_pool_do_not_lock_out_a_phone_that_was_working(
        ros_context, executor, port):
    """Eight addresses hold every open waiting place; a stranger is refused 1013, the phone
    whose hello passed a minute ago takes a reserved place and gets its session."""
    attackers = [f'127.0.0.{2 + i}'
                 for i in range(MAX_UNAUTHENTICATED // MAX_UNAUTHENTICATED_PER_IP)]
    with running_bridge(ros_context, executor, port, hello_timeout_s=60.0):
        async def go() -> tuple[int | None, bool]:
            async with phone(port) as p:                 # 127.0.0.1 is known from now on
                assert p.connected
            idle: list[ClientConnection] = []
            try:
                for address in attackers:
                    for _ in range(MAX_UNAUTHENTICATED_PER_IP):
                        idle.append(await connect(f'ws://127.0.0.1:{port}/v1',
                                                  local_addr=(address, 0)))
                await asyncio.sleep(0.2)
                stranger, _ = await _close_code_of(port, _hello(), '127.0.0.99')
                async with phone(port) as again:
                    await again.send_frame(CAMERA_POSE, image=JPEG)
                    return stranger, again.connected
            finally:
                for ws in idle:
                    await ws.close()
        assert asyncio.run(go()) == (codes.CLOSE_TRY_AGAIN, True)


def test_the_reserved_places_are_for_known_addresses_only_and_come_back() -> None:
    gate = HelloGate(max_total=2, max_per_address=2, reserved=1, known_for_s=60.0)
    now = 10**12
    gate.passed('10.0.0.1', now)
    tickets = [gate.admit('10.0.0.9', now), gate.admit('10.0.0.8', now)]
    assert all(tickets) and gate.admit('10.0.0.7', now) is None        # open places gone
    kept = gate.admit('10.0.0.1', now)
    assert kept is not None and kept.reserve                           # a known address
    assert gate.admit('10.0.0.1', now) is None                         # the reserve is 1
    kept.release()
    assert gate.admit('10.0.0.1', now + 61 * 10**9) is None            # no longer known
    tickets[0].release()
    assert gate.admit('10.0.0.7', now) is not None


def test_bad_tokens_past_the_budget_are_refused_at_once_even_the_right_one(
        ros_context, executor, port):
    """After the address's burst of bad tokens its hellos are refused without their token
    being compared (so guessing gains nothing), until the budget refills."""
    burst = int(BAD_TOKENS_PER_IP[1])
    with running_bridge(ros_context, executor, port):
        async def go() -> list[str]:
            guesses = await asyncio.gather(*(_close_code_of(port, _hello(token='guess'))
                                             for _ in range(burst)))
            reasons = [reason for _, reason in guesses]
            with pytest.raises(PhoneClientError) as err:
                await phone(port).connect()
            assert err.value.code == codes.CLOSE_BAD_TOKEN
            reasons.append(str(err.value))
            await asyncio.sleep(1.5 / BAD_TOKENS_PER_IP[0])
            async with phone(port) as p:
                assert p.connected
            return reasons
        reasons = asyncio.run(go())
    assert reasons[:burst] == ['bad token'] * burst
    assert 'too many bad tokens' in reasons[-1]


def test_guessing_from_many_addresses_never_refuses_the_right_token_from_a_clean_one(
        ros_context, executor, port):
    """32 addresses guessing at once spend the shared bad-token budget (the later guesses
    are refused unheard), while the right token from an address that never guessed is
    heard: its hello is checked (here refused for its missing camera, not its token)."""
    attackers = [f'127.0.0.{10 + i}' for i in range(32)]
    with running_bridge(ros_context, executor, port):
        async def go() -> tuple[list[str], tuple[int | None, str]]:
            reasons: list[str] = []
            for _ in range(2):
                guesses = await asyncio.gather(*(
                    _close_code_of(port, _hello(token='guess'), a) for a in attackers),
                    _close_code_of(port, _hello(), '127.0.0.200'))
                reasons += [reason for _, reason in guesses[:-1]]
                clean = guesses[-1]
            return reasons, clean
        reasons, clean = asyncio.run(go())
    assert any(r.startswith('too many bad tokens') for r in reasons)   # the shared budget
    assert clean[0] == codes.CLOSE_BAD_HELLO and 'camera' in clean[1], clean


@pytest.mark.parametrize('device', ['pocket\n', 'pocket\nleft', ' pocket'])
def test_a_device_name_that_only_starts_like_one_is_a_bad_hello(ros_context, executor, port,
                                                                device):
    with running_bridge(ros_context, executor, port) as bridge:
        code, _ = asyncio.run(_close_code_of(port, _hello(device=device)))
        assert bridge.server.internal_errors == 0
    assert code == codes.CLOSE_BAD_HELLO


def test_a_map_key_that_is_not_a_string_is_malformed_and_the_session_lives_on(
        ros_context, executor, port):
    with running_bridge(ros_context, executor, port) as bridge:
        async def go() -> str:
            async with phone(port) as p:
                await p.send_raw(msgpack.packb({'type': 'intervene', 7: 'x'}))
                error = await asyncio.wait_for(p.errors.get(), 5)
                assert p.connected
                return error.code
        assert asyncio.run(go()) == codes.MALFORMED
        assert bridge.server.internal_errors == 0


def _bridge_topics(bridge: object, device: str) -> list[str]:
    """The topics of ``device`` the bridge node publishes or subscribes to."""
    node = bridge  # a PhoneBridgeNode
    found = [*node.get_publisher_names_and_types_by_node('phone_bridge', '/'),  # type: ignore
             *node.get_subscriber_names_and_types_by_node('phone_bridge', '/')]  # type: ignore
    return sorted(name for name, _ in found if name.startswith(f'/{device}/'))


async def _refusal(port: int, device: str) -> int | None:
    with pytest.raises(PhoneClientError) as err:
        await phone(port, device=device).connect()
    return err.value.code


def test_a_device_beyond_the_cap_is_refused_and_the_others_stream_on(ros_context, executor,
                                                                     port):
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port, max_devices=2) as bridge:
        async def go() -> tuple[int | None, int | None]:
            async with phone(port) as left, phone(port, device='pocket_right'):
                refused = await _refusal(port, 'pocket_third')
                await left.send_frame(CAMERA_POSE)
                await asyncio.to_thread(wait_until, lambda: poses, 10.0, 'a frame')
                assert left.connected
            # Gone but recent (idle_device_s not over): the names still count.
            return refused, await _refusal(port, 'pocket_third')
        assert asyncio.run(go()) == (codes.CLOSE_TOO_MANY_DEVICES,) * 2
        assert _bridge_topics(bridge, 'pocket_third') == []


def test_a_device_off_the_allow_list_is_refused(ros_context, executor, port):
    with running_bridge(ros_context, executor, port, devices=['pocket_left']) as bridge:
        async def go() -> tuple[int | None, bool]:
            code = await _refusal(port, 'intruder')
            async with phone(port) as p:
                return code, p.connected
        assert asyncio.run(go()) == (codes.CLOSE_DEVICE_NOT_ALLOWED, True)
        assert _bridge_topics(bridge, 'intruder') == []


def test_the_extras_cap_holds_across_reconnects(ros_context, executor, port):
    with running_bridge(ros_context, executor, port) as bridge:
        async def go() -> list[str]:
            codes_seen = []
            for names in (range(MAX_EXTRAS_NAMES), range(MAX_EXTRAS_NAMES, MAX_EXTRAS_NAMES + 4)):
                async with phone(port) as p:
                    for i in names:
                        await p.send_frame(CAMERA_POSE, extras={f'x{i}': [0.0]})
                    await p.send_frame(CAMERA_POSE, extras={'x0': [1.0]})   # a known name
                    await asyncio.sleep(0.3)
                    while not p.errors.empty():
                        codes_seen.append(p.errors.get_nowait().code)
                while bridge.server.devices():       # the bridge has ended that session
                    await asyncio.sleep(0.05)
            return codes_seen
        assert asyncio.run(go()) == [codes.MALFORMED] * 4
        extras = [t for t in _bridge_topics(bridge, 'pocket_left') if '/extras/' in t]
        assert len(extras) == MAX_EXTRAS_NAMES


def test_an_idle_device_loses_its_topics_and_may_come_back(ros_context, executor, port):
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port, idle_device_s=0.5, max_devices=1
                        ) as bridge:
        async def session(device: str) -> None:
            async with phone(port, device=device) as p:
                await p.send_frame(CAMERA_POSE, extras={'force': [1.0]})
                await asyncio.sleep(0.2)

        asyncio.run(session('pocket_left'))
        assert '/pocket_left/extras/force' in _bridge_topics(bridge, 'pocket_left')
        wait_until(lambda: _bridge_topics(bridge, 'pocket_left') == [], 10.0,
                   'the idle device\'s topics destroyed')
        asyncio.run(session('pocket_right'))       # its place under max_devices is free
        wait_until(lambda: _bridge_topics(bridge, 'pocket_right') == [], 10.0, 'idle again')
        poses.clear()

        async def back() -> None:
            async with phone(port) as p:
                await p.send_frame(CAMERA_POSE)
                await asyncio.to_thread(wait_until, lambda: poses, 10.0, 'a frame after')
        asyncio.run(back())
        assert bridge.server.internal_errors == 0


def test_a_start_flood_publishes_at_most_the_allowed_starts(ros_context, executor, port):
    col = Collector(ros_context, executor)
    events = col.watch('/pocket_left/episode', String)
    with running_bridge(ros_context, executor, port) as bridge:
        async def go() -> tuple[list[str], float]:
            async with phone(port) as p:
                loop = asyncio.get_running_loop()
                began = loop.time()
                for i in range(100):
                    await p.start_episode(episode=f'flood{i}')
                elapsed = loop.time() - began
                await p.stop_episode('flood0')
                await asyncio.sleep(0.5)
                errors = []
                while not p.errors.empty():
                    errors.append(p.errors.get_nowait().code)
                return errors, elapsed
        errors, elapsed = asyncio.run(go())
        wait_until(lambda: any(event_from_msg(m).action == 'stop' for m in events), 10.0,
                   'the stop')
        assert bridge.server.internal_errors == 0
    starts = [e for e in map(event_from_msg, events) if e.action == 'start']
    assert 1 <= len(starts) <= STARTS_PER_S[1] + STARTS_PER_S[0] * elapsed + 1
    assert codes.RATE_LIMITED in errors


def test_a_start_with_no_writer_gets_not_ready_and_is_aborted(ros_context, executor, port):
    col = Collector(ros_context, executor)
    events = col.watch('/pocket_left/episode', String)
    with running_bridge(ros_context, executor, port, start_ack_timeout_s=0.5):
        async def go() -> tuple[str, str]:
            async with phone(port) as p:
                episode = await p.start_episode(episode='lonely')
                error = await asyncio.wait_for(p.errors.get(), 10)
                with pytest.raises(PhoneClientError, match='in 2 tries'):
                    await p.start_episode(retry_until_recording=True, tries=2)
                return episode, error.code + ': ' + error.message
        episode, error = asyncio.run(go())
        wait_until(lambda: len(events) >= 6, 10.0, 'starts and aborts')
    assert error.startswith(f'{codes.NOT_READY}: ') and episode in error
    actions = [(e.action, e.reason) for e in map(event_from_msg, events)]
    assert actions[:2] == [('start', ''),
                           ('abort', 'no dataset writer acknowledged the start')]


def test_with_a_writer_a_start_right_after_the_welcome_is_recorded(
        ros_context, executor, port, tmp_path: Path):
    writer = writer_node(ros_context, tmp_path / 'data')
    executor.add_node(writer)
    try:
        with running_bridge(ros_context, executor, port, start_ack_timeout_s=1.0):
            async def go() -> str:
                async with phone(port) as p:
                    episode = await p.start_episode(retry_until_recording=True)
                    await p.send_frame(CAMERA_POSE)
                    await p.stop_episode(episode)
                    ack = await asyncio.wait_for(p.episode_ack.get(), 10)
                    while ack.action != 'stop':
                        ack = await asyncio.wait_for(p.episode_ack.get(), 10)
                    return ack.status
            assert asyncio.run(go()) in ('saved', 'incomplete')
    finally:
        executor.remove_node(writer)
        writer.destroy_node()


def test_connections_past_the_fd_budget_are_refused_and_loop_errors_are_rate_limited(
        ros_context, executor, port, caplog):
    with running_bridge(ros_context, executor, port) as bridge:
        server = bridge.server
        assert server.max_connections > 0
        server.max_connections = 1
        async def go() -> tuple[int | None, str]:
            async with phone(port) as p:
                one_more = await _close_code_of(port, _hello())
                assert p.connected
                return one_more
        code, reason = asyncio.run(go())
        assert code == codes.CLOSE_TRY_AGAIN and 'connections at most' in reason
        loop = server._loop
        assert loop is not None
        with caplog.at_level(logging.ERROR, logger='robopocket_ros.bridge.server'):
            for _ in range(200):
                loop.call_soon_threadsafe(loop.call_exception_handler, {
                    'message': 'socket.accept() out of system resource',
                    'exception': OSError(24, 'Too many open files')})
            wait_until(lambda: server.internal_errors >= 200, 10.0, 'the errors handled')
    lines = [r for r in caplog.records if 'event loop error' in r.getMessage()]
    assert len(lines) <= 2         # the first with its traceback, the rest in one count


class _ThreadSink:
    """A BridgeSink that notes which thread made each call."""

    def __init__(self) -> None:
        self.threads: dict[str, set[str]] = defaultdict(set)

    def _note(self, call: str) -> None:
        self.threads[call].add(threading.current_thread().name)

    def session_started(self, info: Any) -> None:
        self._note('session_started')

    def add_extras(self, info: Any, names: frozenset[str]) -> None:
        self._note('add_extras')

    def device_idle(self, device: str) -> None:
        self._note('device_idle')

    def frame(self, info: Any, frame: Any) -> None:
        self._note('frame')

    def episode(self, info: Any, event: Any) -> None:
        self._note('episode')

    def episode_writers(self, info: Any) -> int:
        return 0

    def intervene(self, info: Any, stamp_ns: int) -> None:
        self._note('intervene')

    def robot_base(self, info: Any, pose_world: Any, stamp_ns: int) -> None:
        self._note('robot_base')

    def session_ended(self, info: Any, reason: str) -> None:
        self._note('session_ended')


def test_entities_are_made_and_destroyed_off_the_server_loop(port):
    sink = _ThreadSink()
    server = PhoneBridgeServer(BridgeSettings(token=TOKEN, port=port, idle_device_s=0.2),
                               sink)
    server.start()
    try:
        async def go() -> None:
            async with phone(port) as p:
                await p.send_frame(CAMERA_POSE, extras={'force': [1.0]})
                await p.send_frame(CAMERA_POSE, extras={'force': [2.0]})
                await asyncio.sleep(0.2)
        asyncio.run(go())
        wait_until(lambda: 'device_idle' in sink.threads, 10.0, 'the idle device')
    finally:
        server.stop()
    workers = {sink.threads[c].pop() for c in ('session_started', 'add_extras', 'device_idle')}
    assert len(workers) == 1 and workers.pop().startswith('phone-bridge-entities')
    assert sink.threads['frame'] == sink.threads['session_ended'] == {'phone-bridge'}
