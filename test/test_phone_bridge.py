"""The phone bridge over a real WebSocket and real DDS (loopback, own domain)."""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import MISSING, fields, replace
from typing import Any

import msgpack
import numpy as np
import pytest
from bridge_rig import CAMERA, JPEG, TCP_IN_CAMERA, TOKEN, Collector, phone, running_bridge
from conftest import free_port, wait_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import CameraInfo, CompressedImage, JointState
from std_msgs.msg import Header, String

from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.trajectory import ForesightMeta, Trajectory
from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.geometry import (
    arkit_to_world,
    matrix_from_pose7,
    matrix_to_pose7,
    tcp_from_arkit_camera,
    world_to_arkit,
)
from robopocket_ros.msg_adapters.diagnostics import verdicts_to_array
from robopocket_ros.msg_adapters.time import from_time_msg
from robopocket_ros.msg_adapters.trajectory import foresight_meta_to_msg, trajectory_to_path
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED
from robopocket_ros.phone import PhoneClientError
from robopocket_ros.protocol import Foresight, Frame, Hello, Pong, encode, parse_server
from robopocket_ros.protocol import errors as codes
from robopocket_ros.wire.decode import pose_of

CAMERA_POSE = (0.3, 1.2, -0.4, 0.1, 0.2, -0.3, float(np.sqrt(1 - 0.14)))


@pytest.fixture
def port() -> int:
    return free_port()


def _run(coro: object) -> object:
    return asyncio.run(coro)  # type: ignore[arg-type]


def test_frame_publishes_tcp_pose_in_world_image_gripper_tracking_and_extras(
        ros_context, executor, port):
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    images = col.watch('/pocket_left/camera/image/compressed', CompressedImage)
    grippers = col.watch('/pocket_left/gripper', JointState)
    tracking = col.watch('/pocket_left/tracking', DiagnosticStatus)
    forces = col.watch('/pocket_left/extras/force', JointState)
    infos = col.watch('/pocket_left/camera/camera_info', CameraInfo, latched=True)
    with running_bridge(ros_context, executor, port):
        async def go() -> int:
            async with phone(port, clock_offset_ns=3_700_000_000) as p:
                frame = await p.send_frame(CAMERA_POSE, gripper_width=0.042, image=JPEG,
                                           tracking='limited_relocalizing', features=17,
                                           extras={'force': [1.5, -2.0, 0.25]})
                await asyncio.to_thread(wait_until, lambda: forces and poses and images,
                                        10.0, 'frame topics')
                return frame.stamp_ns
        stamp = _run(go())
        wait_until(lambda: infos, 10.0, 'camera info')
    tcp, pose_stamp, frame_id = pose_of(poses[0])
    want = tcp_from_arkit_camera(matrix_from_pose7(CAMERA_POSE), matrix_from_pose7(TCP_IN_CAMERA))
    np.testing.assert_allclose(tcp, want, atol=1e-9)
    assert frame_id == 'world'
    assert abs(pose_stamp - (stamp - 3_700_000_000)) < 5_000_000   # loopback: ms-accurate
    assert bytes(images[0].data) == JPEG
    assert images[0].header.frame_id == 'pocket_left/camera_optical'
    assert from_time_msg(images[0].header.stamp) == pose_stamp
    assert grippers[0].position[0] == pytest.approx(0.042)
    assert tracking[0].message == 'limited_relocalizing'
    assert list(forces[0].position) == [1.5, -2.0, 0.25]
    assert list(forces[0].name) == ['force.0', 'force.1', 'force.2']
    assert from_time_msg(forces[0].header.stamp) == pose_stamp
    assert infos[0].distortion_model == 'equidistant'
    assert infos[0].width == 640


def test_bad_token_closes_4001_and_creates_no_publishers(ros_context, executor, port):
    with running_bridge(ros_context, executor, port) as bridge:
        async def go() -> int | None:
            with pytest.raises(PhoneClientError) as err:
                await phone(port, device='intruder', token='wrong').connect()
            return err.value.code
        assert _run(go()) == codes.CLOSE_BAD_TOKEN
        names = [name for name, _ in bridge.get_topic_names_and_types()]
        assert not [n for n in names if n.startswith('/intruder/')]
        assert bridge.server.devices() == []


def test_duplicate_device_closes_4009_and_first_session_lives_on(ros_context, executor, port):
    with running_bridge(ros_context, executor, port) as bridge:
        async def go() -> tuple[int | None, bool]:
            async with phone(port) as first:
                with pytest.raises(PhoneClientError) as err:
                    await phone(port).connect()
                await asyncio.sleep(0.2)
                return err.value.code, first.connected
        assert _run(go()) == (codes.CLOSE_DUPLICATE_DEVICE, True)
        wait_until(lambda: bridge.server.devices() == [], 5.0, 'session cleanup')


def test_oversize_message_closes_1009(ros_context, executor, port):
    with running_bridge(ros_context, executor, port, max_message_bytes=65536):
        async def go() -> int | None:
            p = phone(port)
            await p.connect()
            await p.send_frame(CAMERA_POSE, image=JPEG + bytes(70000))
            return await p.wait_closed()
        assert _run(go()) == codes.CLOSE_TOO_BIG


def test_text_frame_gets_malformed_error_and_session_lives_on(ros_context, executor, port):
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port):
        async def go() -> str:
            async with phone(port) as p:
                await p.send_raw('{"type": "frame"}')
                error = await asyncio.wait_for(p.errors.get(), 5)
                await p.send_frame(CAMERA_POSE)
                await asyncio.to_thread(wait_until, lambda: poses, 10.0, 'frame after error')
                return error.code
        assert _run(go()) == codes.MALFORMED


@pytest.mark.parametrize(('hello', 'code'), [
    ({'type': 'frame'}, codes.CLOSE_BAD_HELLO),
    ({'type': 'hello', 'protocol': 2, 'token': TOKEN}, codes.CLOSE_UNSUPPORTED_PROTOCOL),
    ({'type': 'hello', 'protocol': 1, 'token': TOKEN, 'device': 'Bad-Name'},
     codes.CLOSE_BAD_HELLO),
])
def test_bad_hello_gets_its_close_code(ros_context, executor, port, hello, code):
    import msgpack
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    with running_bridge(ros_context, executor, port):
        async def go() -> int | None:
            async with connect(f'ws://127.0.0.1:{port}/v1') as ws:
                await ws.send(msgpack.packb(hello))
                with pytest.raises(ConnectionClosed):
                    await ws.recv()
                return ws.close_code
        assert _run(go()) == code


def test_no_hello_within_5_s_closes_4008(ros_context, executor, port):
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    with running_bridge(ros_context, executor, port):
        async def go() -> int | None:
            async with connect(f'ws://127.0.0.1:{port}/v1') as ws:
                with pytest.raises(ConnectionClosed):
                    await asyncio.wait_for(ws.recv(), 10)
                return ws.close_code
        assert _run(go()) == codes.CLOSE_HELLO_TIMEOUT


def test_phone_dropping_mid_episode_gets_abort_event(ros_context, executor, port):
    col = Collector(ros_context, executor)
    events = col.watch('/pocket_left/episode', String)
    with running_bridge(ros_context, executor, port) as bridge:
        async def go() -> str:
            p = phone(port, user='ana', rig='bench')
            await p.connect()
            episode = await p.start_episode(kind='correction', task='sort')
            await asyncio.to_thread(wait_until, lambda: events, 10.0, 'start event')
            p.abort()
            return episode
        episode = _run(go())
        wait_until(lambda: len(events) == 2, 10.0, 'abort event')
        wait_until(lambda: bridge.server.devices() == [], 5.0, 'session cleanup')
    start, abort = (EpisodeEvent.from_json(m.data) for m in events)
    assert (start.action, start.episode, start.kind, start.user, start.rig) == (
        'start', episode, 'correction', 'ana', 'bench')
    assert (abort.action, abort.episode, abort.reason, abort.kind) == (
        'abort', episode, 'disconnected', 'correction')


def test_phone_that_stops_answering_pings_is_closed_4010(ros_context, executor, port):
    with running_bridge(ros_context, executor, port, ping_timeout_s=0.5) as bridge:
        async def go() -> int | None:
            p = phone(port)
            await p.connect()
            p.answer_pings = False
            return await p.wait_closed(10)
        assert _run(go()) == codes.CLOSE_PING_TIMEOUT
        wait_until(lambda: bridge.server.devices() == [], 5.0, 'session cleanup')


def test_reconnect_gets_a_fresh_session(ros_context, executor, port):
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port):
        async def go() -> tuple[str, str]:
            first = phone(port)
            one = await first.connect()
            await first.send_frame(CAMERA_POSE, seq=100)
            first.abort()
            await asyncio.sleep(0.3)
            async with phone(port) as second:
                two = second.welcome
                await second.send_frame(CAMERA_POSE, seq=1)    # seq starts over
                await asyncio.to_thread(wait_until, lambda: len(poses) == 2, 10.0, 'frames')
            assert two is not None
            return one.session, two.session
        one, two = _run(go())
        assert one != two


def test_stale_frame_and_bad_pose_get_errors_and_are_dropped(ros_context, executor, port):
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port):
        async def go() -> list[tuple[str, int | None]]:
            async with phone(port) as p:
                await p.send_frame(CAMERA_POSE, seq=5)
                await p.send_frame(CAMERA_POSE, seq=5)
                await p.send_frame((0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5), seq=6)
                await p.send_frame(CAMERA_POSE, seq=6, image=b'\x89PNG....')
                await p.send_frame(CAMERA_POSE, seq=7)
                await asyncio.to_thread(wait_until, lambda: len(poses) == 2, 10.0, 'frames')
                errors = [await asyncio.wait_for(p.errors.get(), 5) for _ in range(3)]
                return [(e.code, e.seq) for e in errors]
        assert _run(go()) == [(codes.STALE_FRAME, 5), (codes.BAD_POSE, 6), (codes.BAD_IMAGE, 6)]
    assert len(poses) == 2


def test_frames_over_the_rate_limit_get_rate_limited(ros_context, executor, port):
    with running_bridge(ros_context, executor, port, max_frames_per_s=5.0):
        async def go() -> set[str]:
            async with phone(port) as p:
                for _ in range(12):
                    await p.send_frame(CAMERA_POSE)
                first = await asyncio.wait_for(p.errors.get(), 5)
                await asyncio.sleep(0.3)
                rest = [p.errors.get_nowait() for _ in range(p.errors.qsize())]
                return {e.code for e in [first, *rest]}
        assert _run(go()) == {codes.RATE_LIMITED}


def test_intervene_and_robot_base_are_published(ros_context, executor, port):
    col = Collector(ros_context, executor)
    presses = col.watch('/pocket_left/intervene', Header)
    bases = col.watch('/pocket_left/robot_base', PoseStamped, latched=True)
    base = (0.5, 0.0, -1.0, 0.0, 0.7071067811865476, 0.0, 0.7071067811865476)
    with running_bridge(ros_context, executor, port):
        async def go() -> None:
            async with phone(port) as p:
                await p.intervene()
                await p.send_robot_base(base)
                await asyncio.to_thread(wait_until, lambda: presses and bases, 10.0, 'events')
        _run(go())
    pose, _, frame_id = pose_of(bases[0])
    np.testing.assert_allclose(pose, arkit_to_world(matrix_from_pose7(base)), atol=1e-9)
    assert frame_id == 'world'
    assert presses[0].frame_id == 'pocket_left'


def _publisher(bridge, msg_type, topic, qos=EVENTS):
    return bridge.create_publisher(msg_type, topic, qos)


def _halves(query: int, stamp: int, world: np.ndarray, widths: list[float],
            version: str = 'v3', latency_ms: float = 95.5, **uncertainty: Any,
            ) -> tuple[Path, String]:
    """The path and meta of a foresight predicted from the frame at ``stamp`` (the meta
    with ``uncertainty``: spread, gripper_disagreement, samples)."""
    path = trajectory_to_path(Trajectory(world, np.zeros(len(world)), 0.1, stamp + 100_000_000),
                              stamp_ns=stamp)
    return path, foresight_meta_to_msg(ForesightMeta(
        query=query, stamp_ns=stamp, model_version=version, widths=widths, dt=0.1,
        exec_horizon=8, server_latency_ms=latency_ms, **uncertainty))


def _relay_foresights(ros_context, executor, port, frames, answer, count):
    """Send ``frames`` phone frames through a bridge, publish the messages ``answer(i,
    stamp)`` gives for frame i, in order, and let the phone take ``count`` foresights.
    Returns the phone's frame seqs, its foresights, the halves the bridge dropped and the
    server messages the phone could not decode."""
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port) as bridge:
        pubs = {Path: _publisher(bridge, Path, '/pocket_left/foresight/path'),
                String: _publisher(bridge, String, '/pocket_left/foresight/meta')}

        async def go():
            async with phone(port) as p:
                sent = [await p.send_frame(CAMERA_POSE) for _ in range(frames)]
                await asyncio.to_thread(wait_until, lambda: len(poses) == frames and all(
                    pub.get_subscription_count() for pub in pubs.values()), 10.0, 'relay')
                for i, msg in enumerate(poses):
                    for half in answer(i, from_time_msg(msg.header.stamp)):
                        pubs[type(half)].publish(half)
                got = [await asyncio.wait_for(p.foresight.get(), 10) for _ in range(count)]
                return [f.seq for f in sent], got, p.bad_messages
        seqs, got, bad = _run(go())
        return seqs, got, bridge._device('pocket_left').pairer.dropped, bad


def test_foresight_is_relayed_in_arkit_world_for_the_phone_frame_it_was_predicted_from(
        ros_context, executor, port):
    world = np.stack([matrix_from_pose7([0.1 * i, 0.2, 0.3, 0.0, 0.0, 0.3826834, 0.9238795])
                      for i in range(4)])
    widths = [0.01, 0.02, 0.03, 0.04]
    seqs, (got,), _, _ = _relay_foresights(
        ros_context, executor, port, 3,
        lambda i, stamp: _halves(7, stamp, world, widths) if i == 1 else (), 1)
    assert (got.query, got.frame_seq, got.model_version, got.exec_horizon) == (
        7, seqs[1], 'v3', 8)
    assert got.gripper == (0.01, 0.02, 0.03, 0.04)
    assert got.server_latency_ms == 95.5
    np.testing.assert_allclose(matrix_from_pose7(np.array(got.poses)), world_to_arkit(world),
                               atol=1e-9)


def _query_poses(query: int) -> np.ndarray:
    """World TCP poses whose x says which query they belong to."""
    return np.stack([matrix_from_pose7([query, 0.01 * i, 0.3, 0, 0, 0, 1]) for i in range(4)])


def test_a_lost_foresight_meta_costs_that_foresight_only(ros_context, executor, port):
    def answer(query, stamp):
        path, meta = _halves(query, stamp, _query_poses(query), [query / 100] * 4,
                             version=f'v{query}')
        if query == 2:
            return [path]                            # its meta is lost
        return [meta, path] if query % 2 else [path, meta]

    seqs, got, dropped, _ = _relay_foresights(ros_context, executor, port, 6, answer, 5)
    assert [f.query for f in got] == [0, 1, 3, 4, 5]
    for f in got:
        assert (f.frame_seq, f.model_version) == (seqs[f.query], f'v{f.query}')
        assert f.gripper == (f.query / 100,) * 4
        np.testing.assert_allclose(matrix_from_pose7(np.array(f.poses)),
                                   world_to_arkit(_query_poses(f.query)), atol=1e-9)
    assert dropped == 1     # the path of the lost meta's query


PLANS = [[[0.1 * i, 0.2, 0.3 + 0.02 * k, 0.0, 0.0, 0.0, 1.0] for i in range(4)]
         for k in range(3)]
"""Three sampled plans of four waypoints (world), 2 cm apart in height; the first is shown."""
UNSURE = {'spread': [0.0, 0.01, 0.02, 0.04], 'gripper_disagreement': [0.0, 0.0, 0.5, 1.0],
          'samples': PLANS}


def _unsure_halves(query: int, stamp: int) -> tuple[Path, String]:
    return _halves(query, stamp, matrix_from_pose7(np.array(PLANS[0])), [0.02] * 4, **UNSURE)


def test_spread_goes_to_every_phone_and_the_samples_only_to_phones_that_asked(
        ros_context, executor, port):
    wants = {'pocket_left': True, 'pocket_right': False}
    col = Collector(ros_context, executor)
    poses = {d: col.watch(f'/{d}/tcp_pose', PoseStamped) for d in wants}
    with running_bridge(ros_context, executor, port) as bridge:
        pubs = {d: {Path: _publisher(bridge, Path, f'/{d}/foresight/path'),
                    String: _publisher(bridge, String, f'/{d}/foresight/meta')} for d in wants}

        async def go():
            phones = {d: phone(port, d, want_samples=w) for d, w in wants.items()}
            for p in phones.values():
                await p.connect()
            try:
                for p in phones.values():
                    await p.send_frame(CAMERA_POSE)
                await asyncio.to_thread(wait_until, lambda: all(poses.values()) and all(
                    pub.get_subscription_count() for d in pubs.values() for pub in d.values()),
                    10.0, 'frames and relays')
                for d in wants:
                    for half in _unsure_halves(7, from_time_msg(poses[d][0].header.stamp)):
                        pubs[d][type(half)].publish(half)
                return {d: await asyncio.wait_for(p.foresight.get(), 10)
                        for d, p in phones.items()}
            finally:
                for p in phones.values():
                    await p.close()
        got = _run(go())
    for f in got.values():
        assert (f.query, f.spread, f.gripper_disagreement) == (
            7, tuple(UNSURE['spread']), tuple(UNSURE['gripper_disagreement']))
    samples = got['pocket_left'].samples
    assert got['pocket_right'].samples is None
    assert samples is not None and [len(plan) for plan in samples] == [4, 4, 4]
    np.testing.assert_allclose(matrix_from_pose7(np.array(samples).reshape(-1, 7)),
                               world_to_arkit(matrix_from_pose7(np.array(PLANS).reshape(-1, 7))),
                               atol=1e-9)


async def _old_phone_foresight(port: int, publish: Any) -> dict[str, Any]:
    """Play a phone written before the uncertainty keys, at the bytes: its hello (no
    ``want_samples``), a pong for every ping, one frame once synced; ``publish()`` (in a
    thread) answers the frame. Returns the raw map of the first foresight."""
    from websockets.asyncio.client import connect

    hello = Hello(1, TOKEN, 'pocket_left', CAMERA, TCP_IN_CAMERA)
    async with connect(f'ws://127.0.0.1:{port}/v1', compression=None) as ws:
        await ws.send(encode(hello))
        answering = None
        async with asyncio.timeout(20):
            async for data in ws:
                raw = msgpack.unpackb(data)
                if raw['type'] == 'foresight':
                    return raw
                if raw['type'] != 'ping':
                    continue
                await ws.send(encode(Pong(raw['id'], raw['server_ns'], time.time_ns(),
                                          time.time_ns())))
                if answering is None:
                    await ws.send(encode(Frame(1, time.time_ns(), CAMERA_POSE, 'normal', 0,
                                               0.0)))
                    answering = asyncio.create_task(asyncio.to_thread(publish))
    raise AssertionError('the bridge closed the session before a foresight came')


def test_a_phone_from_before_the_uncertainty_keys_keeps_working(ros_context, executor, port):
    """An old phone parses the v1 keys by name and ignores any other key (the codec's rule
    since v1, phone-protocol.md §1). So it is not broken if what it gets is a whole v1
    foresight plus keys it can ignore, and nothing it could not have asked for: no samples,
    and spread and gripper disagreement as plain lists of one number per waypoint."""
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port) as bridge:
        pubs = {Path: _publisher(bridge, Path, '/pocket_left/foresight/path'),
                String: _publisher(bridge, String, '/pocket_left/foresight/meta')}

        def publish() -> None:
            wait_until(lambda: poses and all(p.get_subscription_count() for p in pubs.values()),
                       10.0, 'the frame and the relay')
            for half in _unsure_halves(3, from_time_msg(poses[0].header.stamp)):
                pubs[type(half)].publish(half)
        raw = _run(_old_phone_foresight(port, publish))
    v1_keys = {f.name for f in fields(Foresight) if f.default is MISSING} | {'type'}
    assert set(raw) == v1_keys | {'spread', 'gripper_disagreement'}
    assert all(len(raw[key]) == len(raw['poses']) for key in ('spread', 'gripper_disagreement'))
    as_before = parse_server({key: raw[key] for key in v1_keys})  # what an old parser reads
    assert (as_before.query, as_before.gripper) == (3, (0.02,) * 4)
    assert parse_server(raw) == replace(as_before, spread=tuple(UNSURE['spread']),
                                        gripper_disagreement=tuple(
                                            UNSURE['gripper_disagreement']))
    assert parse_server({**raw, 'a_key_from_a_later_bridge': [[1]]}) == parse_server(raw)


def test_a_foresight_with_bad_uncertainty_is_not_relayed_and_the_session_goes_on(
        ros_context, executor, port):
    def answer(query, stamp):
        if query == 0:      # passes the meta's validation, not the protocol's
            return _halves(0, stamp, _query_poses(0), [0.0] * 4,
                           gripper_disagreement=[0.0, 0.0, 0.0, 1.5])
        if query == 1:      # refused by the meta's validation: its path waits unmatched
            return _halves(1, stamp, _query_poses(1), [0.0] * 4, spread=[0.01])
        return _unsure_halves(query, stamp)

    seqs, got, dropped, bad = _relay_foresights(ros_context, executor, port, 3, answer, 1)
    assert [(f.query, f.frame_seq) for f in got] == [(2, seqs[2])]
    assert got[0].spread == tuple(UNSURE['spread']) and got[0].samples is None
    assert (dropped, bad) == (1, 0)     # query 1's path; the phone got nothing it refused


def test_validity_is_relayed_as_feedback_on_the_phone_frame_with_joints(
        ros_context, executor, port):
    col = Collector(ros_context, executor)
    poses = col.watch('/pocket_left/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port) as bridge:
        pub = _publisher(bridge, DiagnosticArray, '/pocket_left/validity')

        async def go():
            async with phone(port) as p:
                frames = [await p.send_frame(CAMERA_POSE) for _ in range(2)]
                await asyncio.to_thread(wait_until, lambda: len(poses) == 2 and
                                        pub.get_subscription_count(), 10.0, 'relay')
                stamp = from_time_msg(poses[1].header.stamp)
                verdict = Verdict('pocket_left', 12, stamp, False, Level.ERROR,
                                  ('unreachable',), joints=(0.1, -0.2, 0.3, 0.0, 0.5, 0.6, 0.7))
                pub.publish(verdicts_to_array([verdict], stamp))
                return frames[1].seq, verdict, await asyncio.wait_for(p.feedback.get(), 10)
        seq, verdict, got = _run(go())
    assert (got.seq, got.valid, got.reasons) == (seq, False, ('unreachable',))
    assert got.joints == pytest.approx(verdict.joints)


def test_episode_ack_and_replay_are_relayed(ros_context, executor, port):
    ack = {'episode': 'e1', 'action': 'stop', 'status': 'saved', 'frames': 300,
           'invalid_frames': 4, 'reason': ''}
    world = [[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0], [0.2, 0.2, 0.3, 0.0, 0.0, 1.0, 0.0]]
    replay = {'episode': 'e1', 'poses': world, 'gripper': [0.01, 0.02], 'valid': [True, False],
              'dt': 0.1}
    with running_bridge(ros_context, executor, port) as bridge:
        pub_ack = _publisher(bridge, String, '/pocket_left/episode_ack')
        pub_replay = _publisher(bridge, String, '/pocket_left/replay')

        async def go():
            async with phone(port) as p:
                await asyncio.to_thread(wait_until, lambda: pub_ack.get_subscription_count()
                                        and pub_replay.get_subscription_count(), 10.0, 'relay')
                pub_ack.publish(String(data=json.dumps(ack)))
                pub_replay.publish(String(data=json.dumps(replay)))
                return (await asyncio.wait_for(p.episode_ack.get(), 10),
                        await asyncio.wait_for(p.replay.get(), 10))
        got_ack, got_replay = _run(go())
    assert (got_ack.episode, got_ack.action, got_ack.status, got_ack.frames,
            got_ack.invalid_frames) == ('e1', 'stop', 'saved', 300, 4)
    assert (got_replay.gripper, got_replay.valid, got_replay.dt) == ((0.01, 0.02),
                                                                      (True, False), 0.1)
    want = matrix_to_pose7(world_to_arkit(matrix_from_pose7(np.array(world))))
    np.testing.assert_allclose(np.array(got_replay.poses), want, atol=1e-9)


def test_model_version_goes_into_welcome_and_to_live_phones(ros_context, executor, port):
    with running_bridge(ros_context, executor, port) as bridge:
        pub = _publisher(bridge, String, '/model/version', LATCHED)

        async def go():
            async with phone(port) as p:
                before = p.welcome.model_version
                pub.publish(String(data=json.dumps({'version': 'ckpt-0007'})))
                changed = await asyncio.wait_for(p.model.get(), 10)
            async with phone(port) as again:
                return before, changed.version, again.welcome.model_version
        assert _run(go()) == (None, 'ckpt-0007', 'ckpt-0007')


def test_phones_are_told_there_is_no_model_when_the_inference_node_goes(
        ros_context, executor, port):
    from rclpy.node import Node

    inference = Node('inference', context=ros_context)     # what it publishes, nothing more
    pub = inference.create_publisher(String, '/model/version', LATCHED)
    pub.publish(String(data=json.dumps({'version': 'v9'})))
    with running_bridge(ros_context, executor, port):
        async def go():
            async with phone(port) as p:
                while p.model_version != 'v9':
                    await asyncio.wait_for(p.model.get(), 10)
                inference.destroy_node()
                gone = await asyncio.wait_for(p.model.get(), 10)
                return gone.version
        assert _run(go()) is None


def test_frame_before_first_pong_is_not_synced(ros_context, executor, port):
    from bridge_rig import CAMERA
    from websockets.asyncio.client import connect

    from robopocket_ros.protocol import Frame, Hello, decode_server, encode

    with running_bridge(ros_context, executor, port):
        async def go() -> str:
            async with connect(f'ws://127.0.0.1:{port}/v1') as ws:
                await ws.send(encode(Hello(1, TOKEN, 'pocket_left', CAMERA, TCP_IN_CAMERA)))
                await ws.send(encode(Frame(1, time.time_ns(), CAMERA_POSE, 'normal', 0, 0.0)))
                while True:
                    msg = decode_server(await asyncio.wait_for(ws.recv(), 5))
                    if msg.type == 'error':
                        return msg.code
        assert _run(go()) == codes.NOT_SYNCED


def test_bridge_with_a_certificate_serves_wss(ros_context, executor, port, tmp_path):
    import ssl

    from bridge_rig import CAMERA

    from robopocket_ros.phone import PhoneClient
    from robopocket_ros.web.certificate import write_certificate

    files = write_certificate(tmp_path, ['127.0.0.1'])
    context = ssl.create_default_context(cafile=str(files.cert))
    with running_bridge(ros_context, executor, port, tls_cert=str(files.cert),
                        tls_key=str(files.key)):
        async def go() -> tuple[str, bool]:
            secure = PhoneClient(f'wss://127.0.0.1:{port}/v1', TOKEN, 'pocket_left', CAMERA,
                                 ssl_context=context)
            welcome = await secure.connect()
            await secure.close()
            with pytest.raises(PhoneClientError):
                await phone(port, device='pocket_plain').connect(timeout=2)
            return welcome.session, True
        session, refused_plain = _run(go())
    assert len(session) == 32 and refused_plain


def test_a_session_publishes_only_under_its_own_device(ros_context, executor, port):
    col = Collector(ros_context, executor)
    mine = col.watch('/pocket_left/tcp_pose', PoseStamped)
    theirs = col.watch('/pocket_right/tcp_pose', PoseStamped)
    with running_bridge(ros_context, executor, port) as bridge:
        async def go() -> None:
            async with phone(port, device='pocket_left') as p:
                for _ in range(5):
                    await p.send_frame(CAMERA_POSE, extras={'probe': [1.0]})
                await asyncio.to_thread(wait_until, lambda: len(mine) == 5, 10.0, 'frames')
        _run(go())
        names = {name for name, _ in bridge.get_publisher_names_and_types_by_node(
            'phone_bridge', '/')}
    assert theirs == []
    assert '/pocket_left/extras/probe' in names
    assert not [n for n in names if n.startswith('/pocket_right/')]
