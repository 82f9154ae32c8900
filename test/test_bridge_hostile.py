"""What an unauthenticated or careless peer can cost the bridge (docs/security.md): bounded
work before the hello passes, a budget of waiting connections and bad tokens, clipped log
lines, and a recording phone that keeps streaming through all of it."""

from __future__ import annotations

import asyncio
import logging

import msgpack
import pytest
from bridge_rig import JPEG, TOKEN, Collector, phone, running_bridge
from conftest import free_port, wait_until
from geometry_msgs.msg import PoseStamped
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from robopocket_ros.bridge.gate import (
    BAD_TOKENS_PER_IP,
    MAX_CLOSE_REASON,
    MAX_UNAUTHENTICATED_PER_IP,
)
from robopocket_ros.bridge.server import CLOSE_TRY_AGAIN, PRE_AUTH_MAX_BYTES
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


async def _close_code_of(port: int, data: bytes) -> tuple[int | None, str]:
    """Send one message as the first of a connection; the close code and reason it gets."""
    async with connect(f'ws://127.0.0.1:{port}/v1', max_size=None) as ws:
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
    big = JPEG + bytes(2 * PRE_AUTH_MAX_BYTES)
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
    assert code == CLOSE_TRY_AGAIN and 'try again later' in reason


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
