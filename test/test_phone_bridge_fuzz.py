"""Fuzz a live bridge: random and mutated messages never crash it nor disturb other phones."""

from __future__ import annotations

import asyncio
import random
import time
from typing import Any

import msgpack
import pytest
from bridge_rig import CAMERA, JPEG, TCP_IN_CAMERA, TOKEN, Collector, phone, running_bridge
from conftest import free_port, wait_until
from geometry_msgs.msg import PoseStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from websockets.sync.client import connect

from robopocket_ros.protocol import (
    Episode,
    Frame,
    Hello,
    Intervene,
    Pong,
    RobotBase,
    encode,
    to_wire,
)

POSE = (0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0)
VALID = [
    Frame(1, 1, POSE, 'normal', 5, 0.02, JPEG, {'force': (1.0,)}),
    Frame(2, 2, POSE, 'limited_initializing', 0, 0.0),
    Episode('start', 'e1', 'demo', 'sort'), Episode('stop', 'e1'), Intervene(5),
    RobotBase(POSE), Pong(1, 2, 3, 4),
    Hello(1, TOKEN, 'pocket_left', CAMERA, TCP_IN_CAMERA),
]
"""Messages the mutations start from (the hypothesis test's frames are stale on purpose)."""


def _current(seq: int) -> list[Frame | Episode | Intervene | RobotBase | Pong | Hello]:
    """VALID with frames of the next seq stamped now, so unmutated ones get published."""
    now = time.time_ns()
    return [Frame(seq, now, POSE, 'normal', 5, 0.02, JPEG, {'force': (1.0,)}),
            Frame(seq + 1, now, POSE, 'limited_initializing', 0, 0.0), *VALID[2:]]
LIMITS = {'max_frames_per_s': 1e5, 'max_messages_per_s': 1e6, 'ping_timeout_s': 120.0}
STREAM_FRAMES = 300


def _mutate(rng: random.Random, valid: list[Any]) -> bytes | str:
    """One hostile message: valid ones as they are, with flipped bits, cut short, fields
    swapped, or junk."""
    base = encode(rng.choice(valid))
    choice = rng.randrange(8)
    if choice == 7:
        return base
    if choice == 0:
        data = bytearray(base)
        for _ in range(rng.randint(1, 8)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        return bytes(data)
    if choice == 1:
        return base[:rng.randrange(len(base))]
    if choice == 2:
        return rng.randbytes(rng.randint(0, 200))
    if choice == 3:
        raw = to_wire(rng.choice(valid))
        key = rng.choice(sorted(raw))
        raw[key] = rng.choice([None, -1, 2**64 - 1, 1e308, float('nan'), '', 'x' * 300, [],
                               {}, [float('inf')] * 7, b'\xff\xd8', True, {'a': [1] * 9}])
        return msgpack.packb(raw, use_bin_type=True)
    if choice == 4:
        raw = to_wire(rng.choice(valid))
        raw['type'] = rng.choice(['frame', 'hello', 'pong', 'episode', 'robot_base', 'zap',
                                  'intervene', 'welcome', 'ping'])
        return msgpack.packb(raw, use_bin_type=True)
    if choice == 5:
        return rng.choice(['', 'hello', '{"type":"frame"}', '\x00' * 10])
    return msgpack.packb([[[[[[[[[[rng.random()]]]]]]]]]] * rng.randint(1, 20))


@pytest.fixture
def live(ros_context, executor):
    """A bridge on a free port with generous limits, and a collector for the streamer."""
    col = Collector(ros_context, executor)
    streamed = col.watch('/pocket_right/tcp_pose', PoseStamped)
    fuzzed = col.watch('/pocket_left/tcp_pose', PoseStamped)
    port = free_port()
    with running_bridge(ros_context, executor, port, **LIMITS) as bridge:
        yield bridge, port, streamed, fuzzed


@pytest.fixture
def fuzz_socket(live):
    """One synchronous session (device pocket_fuzz) that every hypothesis example reuses."""
    _, port, _, _ = live
    with connect(f'ws://127.0.0.1:{port}/v1', max_size=None, max_queue=None) as ws:
        ws.send(encode(Hello(1, TOKEN, 'pocket_fuzz', CAMERA, TCP_IN_CAMERA)))
        ws.recv(timeout=5)
        yield ws


def test_seeded_mutations_leave_bridge_and_other_phone_intact(live):
    """10,000 messages from a synced phone (it answers pings), unmutated frames among them
    current: some are published, the rest refused; every reply decodes, and the other
    phone's frames all arrive."""
    bridge, port, streamed, fuzzed = live

    async def go() -> tuple[bool, int]:
        fuzzer = phone(port, device='pocket_left')
        streamer = phone(port, device='pocket_right')
        await fuzzer.connect()
        await streamer.connect()

        async def stream() -> None:
            for _ in range(STREAM_FRAMES):
                await streamer.send_frame(POSE, image=JPEG, gripper_width=0.03)
                await asyncio.sleep(0.003)

        async def fuzz() -> None:
            rng = random.Random(1234)
            for i in range(10_000):
                await fuzzer.send_raw(_mutate(rng, _current(10 * i + 10)))
                if i % 50 == 0:
                    await asyncio.sleep(0)

        await asyncio.gather(stream(), fuzz())
        await asyncio.to_thread(wait_until, lambda: len(streamed) == STREAM_FRAMES, 20.0,
                                'every streamed frame')
        await asyncio.to_thread(wait_until, lambda: fuzzed, 10.0, 'a fuzzed frame published')
        await asyncio.to_thread(
            wait_until, lambda: bridge.server.stats()['pocket_left'].received >= 10_000, 10.0,
            'every fuzzed message received')
        stats = bridge.server.stats()['pocket_left']
        # Every message was processed: accepted, or refused with a protocol error.
        assert stats.received == stats.accepted + stats.refused
        assert stats.accepted > fuzzer.pongs_sent and stats.refused > 0
        alive = fuzzer.connected and streamer.connected
        bad_replies = fuzzer.bad_messages + streamer.bad_messages
        await fuzzer.close()
        await streamer.close()
        return alive, bad_replies

    assert asyncio.run(go()) == (True, 0)
    assert len(streamed) == STREAM_FRAMES
    assert fuzzed
    assert bridge.server.internal_errors == 0


_leaf = (st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats()
         | st.text(max_size=10) | st.binary(max_size=10))
_value = st.recursive(_leaf, lambda inner: st.lists(inner, max_size=6)
                      | st.dictionaries(st.text(max_size=10), inner, max_size=6), max_leaves=20)
_keys = st.sampled_from(sorted({k for m in VALID for k in to_wire(m)}))


@settings(max_examples=1000, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(message=st.sampled_from(VALID), changes=st.dictionaries(_keys, _value, max_size=4),
       junk=st.binary(max_size=40))
def test_hypothesis_messages_never_break_the_bridge(live, fuzz_socket, message, changes, junk):
    bridge, _, _, _ = live
    raw = to_wire(message)
    raw.update(changes)
    try:
        data = msgpack.packb(raw, use_bin_type=True)
    except (OverflowError, ValueError):
        data = junk
    fuzz_socket.send(data)
    fuzz_socket.send(junk)
    assert bridge.server.internal_errors == 0
    assert 'pocket_fuzz' in bridge.server.devices()
