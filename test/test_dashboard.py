"""The fleet dashboard without a browser: the board's panels from real inputs, and the
bridge's /dashboard/v1 WebSocket (token, snapshots) with phones, writer and validity live."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import pytest
import websockets
from bridge_rig import JPEG, TOKEN, phone, running_bridge
from conftest import free_port
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String
from writer_rig import writer_node

from robopocket_ros.bridge.session import SessionInfo, SessionStats, SessionView
from robopocket_ros.dashboard import FleetBoard
from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.trajectory import ForesightMeta
from robopocket_ros.domain.verdict import Level, Verdict
from robopocket_ros.msg_adapters.diagnostics import verdicts_to_array
from robopocket_ros.msg_adapters.events import json_to_msg
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED
from robopocket_ros.protocol import errors as codes
from robopocket_ros.wire import topics

S = 1_000_000_000
CAMERA = CameraModel('pinhole', 640, 480, 500.0, 500.0, 320.0, 240.0, ())


def _view(device: str, user: str, frames: int, images: int) -> SessionView:
    info = SessionInfo(device=device, session=f's-{device}', camera=CAMERA,
                       tcp_in_camera=(0, 0, 0, 0, 0, 0, 1), rig='', arm='single', user=user,
                       connected_ns=5 * S)
    return SessionView(info, SessionStats(frames=frames, images=images, tracking='normal',
                                          clock_offset_ns=2.5e6, clock_bound_ns=4e5), 'take-1')


def _meta(version: str, latency: float, batch: int) -> ForesightMeta:
    return ForesightMeta(query=0, stamp_ns=S, model_version=version, widths=[0.0], dt=0.1,
                         exec_horizon=8, server_latency_ms=latency,
                         extra={'batch': batch, 'queue': 1})


def test_the_board_turns_the_sessions_inputs_into_every_panel() -> None:
    board = FleetBoard()
    t = 100 * S
    board.tick([_view('pocket_left', 'ana', 0, 0)], t)
    board.tick([_view('pocket_left', 'ana', 60, 30)], t + 2 * S)
    for k in range(10):
        board.on_verdict('pocket_left', k % 5 != 0, () if k % 5 else ('unreachable',),
                         t + 2 * S)
    board.on_episode_event(EpisodeEvent(action='start', episode='take-1', device='pocket_left',
                                        stamp_ns=t, kind='correction', user='ana'))
    board.on_ack('pocket_left', {'episode': 'take-1', 'action': 'discard',
                                 'status': 'discarded', 'frames': 12}, t + S)
    board.on_announced({'episode_id': 'e1', 'user': 'ana', 'kind': 'correction',
                        'status': 'complete', 'frames': 40, 'invalid_frames': 4}, t + S)
    board.on_trainer({'state': 'training', 'step': 10, 'loss': 0.5, 'version': 'v1',
                      'picked_up': {}})
    board.on_trainer({'state': 'training', 'step': 20, 'loss': 0.4, 'version': 'v1',
                      'picked_up': {'e1': 15}})
    board.on_trainer({'state': 'training', 'step': 30, 'loss': 0.3, 'version': 'v2',
                      'picked_up': {'e1': 15}})
    board.on_model('v2', t + 3 * S)
    board.on_foresight('pocket_left', _meta('v2', 80.0, 2), t + 4 * S)
    board.on_dataset({'episodes': 1, 'hours': 0.01, 'disk_bytes': 10, 'free_bytes': 1,
                      'free_warning': True, 'data_root': '/d'})
    board.tick([_view('pocket_left', 'ana', 90, 45)], t + 5 * S)
    snap = board.snapshot()
    json.dumps(snap)
    (device,) = snap['devices']
    assert (device['device'], device['user'], device['connected'], device['recording']) == (
        'pocket_left', 'ana', True, 'take-1')
    assert device['frames_per_s'] == pytest.approx(10.0)         # 30 frames in 3 s
    assert device['images_per_s'] == pytest.approx(5.0)
    assert (device['clock_offset_ms'], device['clock_uncertainty_ms']) == (2.5, 0.4)
    assert device['valid_rate'] == pytest.approx(0.8)
    assert device['top_reasons'] == [['unreachable', 2]]
    assert (device['model_version'], device['foresights']) == ('v2', 1)
    assert device['foresight_age_s'] == pytest.approx(1.0)
    (row,) = snap['episodes']['by_user']
    assert (row['user'], row['kind'], row['saved'], row['discarded'], row['frames'],
            row['invalid_frames']) == ('ana', 'correction', 1, 1, 40, 4)
    assert snap['episodes']['recent'][0]['status'] == 'discarded'
    assert sum(h['saved'] + h['discarded'] for h in snap['episodes']['per_hour']) == 2
    models = snap['models']
    assert models['current'] == 'v2' and models['loss_curve'] == [[10, 0.5], [20, 0.4],
                                                                   [30, 0.3]]
    # e1 was picked up at step 15; v2 is the first model published after it (step 30); its
    # first foresight came 3 s after the announcement.
    assert models['correction_to_foresight_s'] == [{'episode': 'e1', 'seconds': 3.0}]
    assert snap['inference']['queries'] == 1 and snap['inference']['batch_sizes'] == {'2': 1}
    assert snap['inference']['queue_last'] == 1
    assert sum(snap['inference']['latency_hist']['counts']) == 1
    assert snap['dataset']['free_warning'] is True
    board.tick([], t + 20 * S)
    (gone,) = board.snapshot()['devices']
    assert not gone['connected'] and gone['frames_per_s'] == 0.0 and gone['valid_rate'] is None


async def _dashboard(port: int, token: str, snapshots: int) -> tuple[list[dict[str, Any]],
                                                                     int | None]:
    got: list[dict[str, Any]] = []
    async with websockets.connect(f'ws://127.0.0.1:{port}/dashboard/v1',
                                  open_timeout=5) as ws:
        await ws.send(json.dumps({'token': token}))
        try:
            while len(got) < snapshots:
                got.append(json.loads(await asyncio.wait_for(ws.recv(), 10)))
        except websockets.ConnectionClosed:
            pass
        return got, ws.close_code


def test_the_dashboard_socket_needs_the_token_and_shows_the_live_fleet(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    port = free_port()
    writer = writer_node(ros_context, tmp_path / 'data')
    executor.add_node(writer)
    probe = Node('probe', context=ros_context)
    executor.add_node(probe)
    validity = probe.create_publisher(DiagnosticArray,
                                      topics.device_topic('pocket_left', topics.VALIDITY), EVENTS)
    versions = probe.create_publisher(String, topics.MODEL_VERSION, LATCHED)
    try:
        with running_bridge(ros_context, executor, port):
            refused, code = asyncio.run(_dashboard(port, 'wrong', 1))
            assert (refused, code) == ([], codes.CLOSE_BAD_TOKEN)

            async def session() -> list[dict[str, Any]]:
                left = phone(port, device='pocket_left', user='ana')
                right = phone(port, device='pocket_right', user='ben')
                await left.connect()
                await right.connect()
                for _ in range(40):
                    for p in (left, right):
                        await p.send_frame((0, 0, 0, 0, 0, 0, 1), image=JPEG)
                    await asyncio.sleep(0.02)
                episode = await left.start_episode(kind='demo', retry_until_recording=True)
                for _ in range(20):
                    await left.send_frame((0, 0, 0, 0, 0, 0, 1), image=JPEG)
                    await asyncio.sleep(0.02)
                await left.stop_episode(episode)
                ack = await asyncio.wait_for(left.episode_ack.get(), 10)
                while ack.action != 'stop':
                    ack = await asyncio.wait_for(left.episode_ack.get(), 10)
                second = await right.start_episode(kind='correction',
                                                   retry_until_recording=True)
                await right.discard_episode(second, kind='correction')
                stamp = time.time_ns()
                validity.publish(verdicts_to_array([Verdict(
                    'pocket_left', 1, stamp, False, Level.ERROR, ('unreachable',))], stamp))
                versions.publish(json_to_msg({'version': 'dash-v1'}))
                await asyncio.sleep(2.5)
                snaps, _ = await _dashboard(port, TOKEN, 2)
                await left.close()
                await right.close()
                return snaps

            snaps = asyncio.run(session())
    finally:
        writer.destroy_node()
    snap = snaps[-1]
    devices = {d['device']: d for d in snap['devices']}
    assert {d: devices[d]['user'] for d in devices} == {'pocket_left': 'ana',
                                                        'pocket_right': 'ben'}
    assert all(d['connected'] and d['frames'] >= 40 for d in devices.values())
    rows = {(r['user'], r['kind']): r for r in snap['episodes']['by_user']}
    assert rows[('ana', 'demo')]['saved'] == 1
    assert rows[('ben', 'correction')]['discarded'] == 1
    assert snap['models']['current'] == 'dash-v1'
    assert devices['pocket_left']['top_reasons'] == [['unreachable', 1]]
    assert snap['dataset']['episodes'] == 1 and snap['dataset']['disk_bytes'] > 0


def test_non_finite_inputs_never_break_the_snapshot() -> None:
    board = FleetBoard()
    board.on_trainer({'state': 'training', 'step': 3, 'loss': float('nan'), 'version': 'v'})
    board.on_foresight('pocket_left', _meta('v', float('inf'), 1), S)
    board.tick([], 2 * S)
    snap = board.snapshot()
    assert snap['models']['trainer']['loss'] is None and snap['models']['loss_curve'] == []
    assert snap['inference']['queries'] == 1 and snap['inference']['latency_p95_ms'] is None
    board.on_dataset({'episodes': 1, 'hours': float('nan')})
    board.tick([], 3 * S)
    assert board.bad_snapshots == 1 and board.snapshot()['server_time_ns'] == 2 * S
