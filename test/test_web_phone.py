"""The web phone in real chromium against the real bridge, writer and inference nodes."""

from __future__ import annotations

import base64
import hashlib
import math
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import cv2
import msgpack
import numpy as np
import pytest
from bridge_rig import TOKEN, Collector, running_bridge
from conftest import free_port, wait_until
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from playwright.sync_api import Browser, Playwright
from policy_helpers import tiny_image_config, tiny_image_normalizer, tiny_model
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import String
from web_browser import (
    chromium,
    needs_chromium,
    open_page,
    page_url,
    playwright_session,
    status,
    wait_status,
)
from writer_rig import writer_node

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.domain.trajectory import ForesightMeta, Trajectory
from robopocket_ros.geometry import arkit_to_world, matrix_from_pose7, matrix_to_pose7
from robopocket_ros.geometry.frames import tcp_from_arkit_camera
from robopocket_ros.msg_adapters.time import from_time_msg
from robopocket_ros.msg_adapters.trajectory import foresight_meta_to_msg, trajectory_to_path
from robopocket_ros.nodes.inference import InferenceNode
from robopocket_ros.nodes.kit.qos import EVENTS
from robopocket_ros.policy import Checkpoint
from robopocket_ros.protocol import (
    Episode,
    EpisodeAck,
    Error,
    Feedback,
    Foresight,
    Model,
    Ping,
    Replay,
    Welcome,
    encode,
    parse_client,
    to_wire,
    unpack,
)
from robopocket_ros.wire.decode import pose_of

pytestmark = needs_chromium
DEVICE = 'web_phone'
MAGENTA = (255, 0, 255)
AMBER = (255, 176, 0)


@pytest.fixture(scope='module')
def playwright() -> Iterator[Playwright]:
    with playwright_session() as session:
        yield session


@pytest.fixture(scope='module')
def browser(playwright: Playwright) -> Iterator[Browser]:
    with chromium(playwright) as b:
        yield b


def _wait_synced(page: Any) -> dict[str, Any]:
    return wait_status(page, lambda s: s['connected'] and s['synced'] and s['frames_sent'] > 5,
                       'the page to connect, sync and stream')


def test_a_demo_recorded_in_the_page_is_saved_with_its_images_and_poses(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor,
        tmp_path: Path) -> None:
    data, port = tmp_path / 'data', free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    with running_bridge(ros_context, executor, port), \
            open_page(browser, page_url(port, TOKEN, user='ana', task='sort')) as page:
        _wait_synced(page)
        wait_status(page, lambda s: s['images_sent'] > 2, 'camera images')
        page.click('#record-demo')
        take = wait_status(page, lambda s: s['recording'] is not None, 'the take to record')
        episode = take['recording']
        start = status(page)
        wait_status(page, lambda s: s['frames_sent'] > start['frames_sent'] + 60
                    and s['images_sent'] > start['images_sent'] + 8, 'a second of the take')
        page.click('#stop')
        done = wait_status(page, lambda s: (s['last_ack'] or {}).get('action') == 'stop',
                           'the stop to be acknowledged')
        assert done['recording'] is None
        assert page.locator('#ack').inner_text().strip()
    writer.destroy_node()
    ack = done['last_ack']
    assert (ack['episode'], ack['status'], ack['reason']) == (episode, 'saved', '')
    records = DataRoot(data).episodes()
    assert len(records) == 1
    with EpisodeReader(records[0]) as reader:
        meta, frames, topics = reader.meta, reader.frames(), reader.topics()
    assert (meta.client_episode, meta.device, meta.user, meta.task, meta.status) == (
        episode, DEVICE, 'ana', 'sort', 'complete')
    assert len(frames) == ack['frames'] >= 60
    # Images come every sixth frame; the reader holds the newest one on the frames between.
    images = topics[f'/{DEVICE}/camera/image/compressed'][1]
    assert 8 <= images < len(frames)
    with_image = [f for f in frames if f.jpeg is not None]
    image = cv2.imdecode(np.frombuffer(with_image[0].jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape == (480, 640, 3)
    positions = np.array([f.tcp_pose[:3, 3] for f in frames])
    assert np.ptp(positions, axis=0).max() > 0.005        # the synthetic path moves


def test_the_laptop_path_after_place_robot_records_valid_frames(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor,
        tmp_path: Path) -> None:
    """``?pose=synthetic`` with *Place robot* and the default mount: the validator (the
    default Rizon 4) finds the path feasible, so a laptop's test take is valid data."""
    from robopocket_ros.nodes.validator import ValidatorNode

    data, port = tmp_path / 'data', free_port()
    writer = writer_node(ros_context, data)
    validator = ValidatorNode(context=ros_context, parameter_overrides=[
        Parameter('discovery_period_s', value=0.1)])
    for node in (writer, validator):
        executor.add_node(node)
    try:
        with running_bridge(ros_context, executor, port), \
                open_page(browser, page_url(port, TOKEN)) as page:
            _wait_synced(page)
            page.click('#place-robot')
            wait_until(lambda: 'valid' == page.locator('#validity').inner_text(), 60.0,
                       'the first valid verdict')
            page.click('#record-demo')
            wait_status(page, lambda s: s['recording'] is not None, 'the take to record')
            start = status(page)
            wait_status(page, lambda s: s['frames_sent'] > start['frames_sent'] + 240,
                        'four seconds of the take', 60.0)
            page.click('#stop')
            wait_status(page, lambda s: (s['last_ack'] or {}).get('action') == 'stop',
                        'the stop to be acknowledged', 60.0)
    finally:
        for node in (writer, validator):
            executor.remove_node(node)
            node.destroy_node()
    (record,) = DataRoot(data).episodes()
    meta = record.meta
    assert meta.checked_frames >= meta.frames // 2, meta
    assert meta.invalid_frames <= 0.05 * meta.checked_frames, meta.invalid_reasons


def test_a_take_stopped_as_failure_keeps_its_outcome_and_the_valid_tags(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor,
        tmp_path: Path) -> None:
    data, port = tmp_path / 'data', free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    with running_bridge(ros_context, executor, port), \
            open_page(browser, page_url(port, TOKEN)) as page:
        _wait_synced(page)
        page.fill('#tags', 'cup:red, slip bad/tag slip')
        problem = page.locator('#tags-problem')
        assert problem.is_visible() and 'bad/tag' in problem.inner_text()
        assert 'slip' not in problem.inner_text()
        page.click('#record-demo')
        wait_status(page, lambda s: s['recording'] is not None, 'the take to record')
        start = status(page)
        wait_status(page, lambda s: s['frames_sent'] > start['frames_sent'] + 30,
                    'half a second of the take')
        page.click('#stop-failure')
        done = wait_status(page, lambda s: (s['last_ack'] or {}).get('action') == 'stop',
                           'the stop to be acknowledged')
        assert 'bad/tag' in page.locator('#message').inner_text()
        unlabelled, labelled = page.evaluate('''async () => {
            const { buildEpisode } = await import('./messages.js');
            const stop = { action: 'stop', episode: 'web-1', kind: 'demo', task: '',
                           stampNs: 1 };
            return [buildEpisode(stop),
                    buildEpisode({ ...stop, outcome: 'success', tags: ['a.b'] })]
                .map((m) => Array.from(window.robopocket.codec.encode(m)));
        }''')
    writer.destroy_node()
    assert done['last_ack']['status'] == 'saved'
    records = DataRoot(data).episodes()
    assert len(records) == 1
    with EpisodeReader(records[0]) as reader:
        meta = reader.meta
    assert (meta.outcome, meta.tags, meta.status) == ('failure', ('cup:red', 'slip'),
                                                      'complete')
    assert not {'outcome', 'tags'} & set(msgpack.unpackb(bytes(unlabelled)))
    stop = parse_client(unpack(bytes(labelled)))
    assert isinstance(stop, Episode) and (stop.outcome, stop.tags) == ('success', ('a.b',))


def test_discard_leaves_nothing(browser: Browser, ros_context: Context,
                                executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data, port = tmp_path / 'data', free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    with running_bridge(ros_context, executor, port), \
            open_page(browser, page_url(port, TOKEN)) as page:
        _wait_synced(page)
        page.evaluate('window.robopocket.recordCorrection()')
        wait_status(page, lambda s: s['recording'] is not None, 'the take to record')
        page.wait_for_timeout(500)
        page.click('#discard')
        done = wait_status(page, lambda s: (s['last_ack'] or {}).get('action') == 'discard',
                           'the discard to be acknowledged')
    writer.destroy_node()
    assert done['last_ack']['status'] == 'discarded'
    assert DataRoot(data).episodes() == []
    assert not list((data / 'episodes').iterdir())


def test_a_wrong_token_is_refused_once_and_said_so(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor) -> None:
    port = free_port()
    with running_bridge(ros_context, executor, port) as bridge, \
            open_page(browser, page_url(port, 'not-the-token')) as page:
        refused = wait_status(page, lambda s: s['error'] is not None, 'the refusal')
        assert 'token' in page.locator('#message').inner_text().lower()
        page.wait_for_timeout(2500)       # longer than the first reconnect backoffs
        later = status(page)
        assert not bridge.server.devices()
    assert not refused['connected'] and not refused['synced']
    assert later['reconnects'] == 0 and later['frames_sent'] == 0


def _spki_hash(cert_pem: bytes) -> str:
    cert = x509.load_pem_x509_certificate(cert_pem)
    der = cert.public_key().public_bytes(serialization.Encoding.DER,
                                         serialization.PublicFormat.SubjectPublicKeyInfo)
    return base64.b64encode(hashlib.sha256(der).digest()).decode()


def test_the_page_loads_and_syncs_over_https_with_a_robopocket_cert_certificate(
        playwright: Playwright, ros_context: Context, executor: SingleThreadedExecutor,
        tmp_path: Path) -> None:
    from robopocket_ros.web.certificate import write_certificate

    files = write_certificate(tmp_path, ['127.0.0.1'])
    port = free_port()
    # Trust exactly this certificate's key, as a phone that installed it would.
    trust = f'--ignore-certificate-errors-spki-list={_spki_hash(files.cert.read_bytes())}'
    with running_bridge(ros_context, executor, port, tls_cert=str(files.cert),
                        tls_key=str(files.key)), chromium(playwright, trust) as browser, \
            open_page(browser, page_url(port, TOKEN, tls=True)) as page:
        assert page.url.startswith('https://')
        synced = _wait_synced(page)
        assert page.evaluate('window.isSecureContext')
    assert synced['connected']


def _css_rgb(colour: str) -> tuple[int, ...]:
    """(r, g, b) of a CSS colour as the page writes them: '#rrggbb' or 'rgb(r, g, b)'."""
    if colour.startswith('#'):
        return tuple(int(colour[i:i + 2], 16) for i in (1, 3, 5))
    return tuple(int(c) for c in colour[4:-1].split(','))


def _checkpoint(path: Path) -> None:
    cfg = tiny_image_config()
    Checkpoint(cfg, tiny_image_normalizer(), tiny_model(cfg, 0).state_dict(),
               'web-v1').save(path)


def _look_at(points: np.ndarray) -> list[float]:
    """An ARKit camera pose (x right, y up, looking along -z) that sees ``points`` from
    the front, far enough back for all of them to fit in the image."""
    centre = points.mean(axis=0)
    forward = np.array([0.0, -0.3, -1.0]) / math.hypot(0.3, 1.0)
    radius = float(np.linalg.norm(points - centre, axis=1).max())
    eye = centre - forward * (3.0 * radius + 0.3)
    z = -forward
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    matrix = np.eye(4)
    matrix[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    matrix[:3, 3] = eye
    return [float(v) for v in matrix_to_pose7(matrix)]


def _project(camera: dict[str, Any], camera_pose: list[float], points: np.ndarray
             ) -> list[tuple[int, int]]:
    """Pinhole projection of ARKit-world points into the page's camera image."""
    world_to_camera = np.linalg.inv(matrix_from_pose7(camera_pose))
    local = (world_to_camera[:3, :3] @ points.T).T + world_to_camera[:3, 3]
    pixels = []
    for x, y, z in local:
        if z < -1e-3:
            u = camera['cx'] + camera['fx'] * x / -z
            v = camera['cy'] - camera['fy'] * y / -z
            if 8 <= u < camera['width'] - 8 and 8 <= v < camera['height'] - 8:
                pixels.append((round(u), round(v)))
    return pixels


def test_foresight_from_the_inference_node_is_drawn_where_the_waypoints_project(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor,
        tmp_path: Path) -> None:
    ckpt = tmp_path / 'web.ckpt'
    _checkpoint(ckpt)
    inference = InferenceNode(context=ros_context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {
            'device': 'cpu', 'discovery_period_s': 0.1, 'checkpoint': str(ckpt),
            'rules.policy': 'pose', 'rules.reach_distance_m': 0.0,
            'samples': 1}.items()])     # one plan: plain magenta (the spread has its tests)
    executor.add_node(inference)
    port = free_port()
    try:
        with running_bridge(ros_context, executor, port), \
                open_page(browser, page_url(port, TOKEN)) as page:
            wait_until(lambda: inference.server.version == 'web-v1', 30.0, 'model loaded')
            wait_status(page, lambda s: s['foresight_received'] >= 1, 'a foresight', 40.0)
            assert 'web-v1' in page.locator('#model').inner_text()
            foresight = page.evaluate('window.robopocket.lastForesight()')
            points = np.array(foresight['poses'], dtype=float)[:, :3]
            view = _look_at(points)
            page.evaluate('pose => window.robopocket.holdPose(pose)', view)
            wait_until(lambda: np.allclose(
                page.evaluate('window.robopocket.lastForesight().camera_pose'), view,
                atol=1e-6), 10.0, 'the preview to be drawn from the held pose')
            drawn = page.evaluate('window.robopocket.lastForesight()')
            camera = page.evaluate('window.robopocket.camera()')
            url = page.evaluate("document.getElementById('preview').toDataURL('image/png')")
            png = base64.b64decode(url.split(',', 1)[1])
            (tmp_path / 'foresight.png').write_bytes(png)
    finally:
        executor.remove_node(inference)
        inference.destroy_node()
    assert drawn['poses'] == foresight['poses']      # one query: the same plan, redrawn
    shot = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR),
                        cv2.COLOR_BGR2RGB)
    assert shot.shape == (camera['height'], camera['width'], 3)
    pixels = _project(camera, drawn['camera_pose'], points)
    assert len(pixels) >= len(points) // 2, 'the look-at view must show the waypoints'
    colours = [tuple(int(c) for c in shot[v, u]) for u, v in pixels]
    assert all(c == MAGENTA for c in colours), list(zip(pixels, colours, strict=True))
    magenta = np.all(shot == MAGENTA, axis=2)
    assert magenta.mean() < 0.2               # circles and lines, not a magenta image


def _preview(page: Any) -> np.ndarray:
    """The preview canvas as an RGB image."""
    url = page.evaluate("document.getElementById('preview').toDataURL('image/png')")
    png = base64.b64decode(url.split(',', 1)[1])
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR),
                        cv2.COLOR_BGR2RGB)


def test_the_preview_draws_the_spread_as_a_tube_and_gripper_disagreement_in_amber(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor) -> None:
    col = Collector(ros_context, executor)
    frames = col.watch(f'/{DEVICE}/tcp_pose', PoseStamped)
    points = np.array([[-0.06 + 0.04 * i, 1.0, -0.8] for i in range(4)])     # ARKit world
    world = arkit_to_world(np.stack([matrix_from_pose7([*p, 0, 0, 0, 1]) for p in points]))
    view = _look_at(points)
    port = free_port()
    with running_bridge(ros_context, executor, port) as bridge, \
            open_page(browser, page_url(port, TOKEN)) as page:
        pubs = {PathMsg: bridge.create_publisher(PathMsg, f'/{DEVICE}/foresight/path', EVENTS),
                String: bridge.create_publisher(String, f'/{DEVICE}/foresight/meta', EVENTS)}
        _wait_synced(page)
        page.evaluate('pose => window.robopocket.holdPose(pose)', view)
        wait_until(lambda: all(p.get_subscription_count() for p in pubs.values()), 10.0,
                   'the relay')

        def drawn(query: int, **uncertainty: Any) -> tuple[dict[str, Any], np.ndarray]:
            stamp = from_time_msg(frames[-1].header.stamp)
            pubs[PathMsg].publish(trajectory_to_path(Trajectory(world, np.zeros(4), 0.1,
                                                                stamp), stamp_ns=stamp))
            pubs[String].publish(foresight_meta_to_msg(ForesightMeta(
                query=query, stamp_ns=stamp, model_version=None, widths=[0.02] * 4, dt=0.1,
                exec_horizon=8, server_latency_ms=5.0, **uncertainty)))
            wait_until(lambda: (page.evaluate('window.robopocket.lastForesight()') or {}).get(
                'query') == query and np.allclose(page.evaluate(
                    'window.robopocket.lastForesight().camera_pose'), view, atol=1e-6),
                10.0, f'foresight {query} drawn from the held pose')
            return page.evaluate('window.robopocket.lastForesight()'), _preview(page)

        plain, plain_shot = drawn(1)
        thin, thin_shot = drawn(2, spread=[0.01] * 4, gripper_disagreement=[0.0] * 4)
        wide, wide_shot = drawn(3, spread=[0.04] * 4, gripper_disagreement=[0.0] * 4)
        torn, torn_shot = drawn(4, spread=[0.01] * 4, gripper_disagreement=[0.0, 0.0, 0.0, 1.0])
        camera = page.evaluate('window.robopocket.camera()')
        assert status(page)['malformed_received'] == 0
    assert (plain['spread'], plain['tube_px']) == (None, None)
    assert [_css_rgb(c) for c in plain['colours']] == [MAGENTA] * 4
    assert (thin['spread'], wide['spread']) == ([0.01] * 4, [0.04] * 4)
    local = (np.linalg.inv(matrix_from_pose7(view)) @ np.c_[points, np.ones(4)].T).T
    depth = -local[:, 2]
    assert thin['tube_px'] == pytest.approx(camera['fx'] * 0.01 / depth)
    assert wide['tube_px'] == pytest.approx(camera['fx'] * 0.04 / depth)
    counts = [int(np.all(shot == MAGENTA, axis=2).sum())
              for shot in (plain_shot, thin_shot, wide_shot)]
    assert counts[0] < counts[1] < counts[2], counts         # a wider spread, a wider tube
    centres = _project(camera, view, points)
    assert len(centres) == 4
    assert [tuple(int(c) for c in torn_shot[v, u]) for u, v in centres] == [MAGENTA] * 3 + [AMBER]
    assert [_css_rgb(c) for c in torn['colours']] == [MAGENTA] * 3 + [AMBER]
    assert [tuple(int(c) for c in plain_shot[v, u]) for u, v in centres] == [MAGENTA] * 4


def test_ar_waypoints_grow_with_their_spread_and_turn_amber(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor) -> None:
    """The XR layer's drawing (xr.js) on a plain WebGL2 canvas: headless chromium has no
    immersive-ar session."""
    port = free_port()
    with running_bridge(ros_context, executor, port), \
            open_page(browser, page_url(port, TOKEN)) as page:
        drawn = page.evaluate('''async () => {
            const { ARSession } = await import('./xr.js');
            const canvas = document.createElement('canvas');
            canvas.width = canvas.height = 200;
            const session = new ARSession({});
            session.gl = canvas.getContext('webgl2');
            if (!session.gl) return null;
            session.setUpGl();
            const gl = session.gl;
            const at = (name) => gl.getUniformLocation(session.pointProgram, name);
            // One waypoint 1 m ahead of a camera with a 100 px focal length.
            const draw = (spread, warn) => {
                gl.viewport(0, 0, 200, 200);
                gl.clear(gl.COLOR_BUFFER_BIT);
                gl.useProgram(session.pointProgram);
                gl.uniformMatrix4fv(at('u_projection'), false,
                                    [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1, -1, 0, 0, -0.2, 0]);
                gl.uniformMatrix4fv(at('u_view'), false,
                                    [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]);
                gl.uniform1f(at('u_focal'), 100);
                gl.uniform4fv(at('u_warn'), [1, 176 / 255, 0, 1]);
                session.drawPath([[0, 0, -1, 0, 0, 0, 1]], [1, 0, 1, 1], 16, spread, warn);
                const pixels = new Uint8Array(200 * 200 * 4);
                gl.readPixels(0, 0, 200, 200, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
                let painted = 0;
                for (let i = 3; i < pixels.length; i += 4) painted += pixels[i] > 0;
                const centre = (100 * 200 + 100) * 4;
                return { painted, centre: Array.from(pixels.slice(centre, centre + 3)),
                         error: gl.getError() };
            };
            return [draw(null, null), draw([0.1], null), draw([0.1], [1])];
        }''')
    if drawn is None:
        pytest.skip('this chromium gives no WebGL2 context')
    plain, wide, torn = drawn
    assert [d['error'] for d in drawn] == [0, 0, 0]
    assert plain['painted'] == 16 * 16                    # the point size of today
    assert wide['painted'] == 36 * 36                     # 16 px + 2 · 100 px · 0.1 m / 1 m
    assert (plain['centre'], wide['centre'], torn['centre']) == (
        list(MAGENTA), list(MAGENTA), list(AMBER))


def test_an_xr_viewer_pose_reaches_ros_as_the_tcp_pose_the_arkit_convention_gives(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor) -> None:
    port = free_port()
    col = Collector(ros_context, executor)
    poses = col.watch(f'/{DEVICE}/tcp_pose', PoseStamped)
    # A viewer 1.4 m up, 0.3 m to the side, turned 30° left and tilted 20° down.
    yaw, pitch = math.radians(30), math.radians(-20)
    q_yaw = np.array([0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)])
    q_pitch = np.array([math.sin(pitch / 2), 0.0, 0.0, math.cos(pitch / 2)])
    x1, y1, z1, w1 = q_yaw
    x2, y2, z2, w2 = q_pitch
    q = [w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
         w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2]
    transform = {'position': {'x': 0.3, 'y': 1.4, 'z': -0.2, 'w': 1.0},
                 'orientation': dict(zip('xyzw', q, strict=True))}
    with running_bridge(ros_context, executor, port), \
            open_page(browser, page_url(port, TOKEN)) as page:
        _wait_synced(page)
        pose = page.evaluate('t => window.robopocket.poseFromXR(t)', transform)
        page.evaluate('pose => window.robopocket.holdPose(pose)', pose)
        tcp_in_camera = page.evaluate('window.robopocket.tcpInCamera()')
        expected = tcp_from_arkit_camera(matrix_from_pose7(pose), matrix_from_pose7(
            tcp_in_camera))
        held_at = len(poses)
        wait_until(lambda: len(poses) > held_at + 30, 10.0, 'frames with the held pose')
        published = pose_of(poses[-1])[0]
    assert np.allclose(published, expected, atol=1e-6), (published, expected)
    assert pose == pytest.approx([0.3, 1.4, -0.2, *q])
    # Position: ROS x = -z_ar, y = -x_ar, z = y_ar, of the TCP offset in the camera.
    offset = matrix_from_pose7(pose)[:3, :3] @ np.array(tcp_in_camera[:3])
    ar = np.array([0.3, 1.4, -0.2]) + offset
    assert expected[:3, 3] == pytest.approx([-ar[2], -ar[0], ar[1]])


SERVER_MESSAGES = [
    Welcome(session='ab' * 16, server_time_ns=1_797_000_000_123_456_789, pred_horizon=16,
            exec_horizon=8, action_dt=0.1, model_version=None),
    Ping(id=7, server_ns=1_797_000_000_123_456_789),
    Foresight(query=3, frame_seq=41, model_version='v2',
              poses=((0.1, 1.2, -0.4, 0.0, 0.0, 0.0, 1.0),) * 2, gripper=(0.02, 0.03),
              dt=0.1, exec_horizon=1, server_latency_ms=12.5),
    Foresight(query=4, frame_seq=42, model_version='v2',
              poses=((0.1, 1.2, -0.4, 0.0, 0.0, 0.0, 1.0),) * 2, gripper=(0.02, 0.03),
              dt=0.1, exec_horizon=1, server_latency_ms=12.5, spread=(0.0, 0.03),
              gripper_disagreement=(0.0, 0.5)),
    Feedback(seq=9, valid=False, reasons=('unreachable',), joints=None),
    Feedback(seq=10, valid=True, reasons=(), joints=(0.0, 0.5, -1.0, 0.0, 1.0, 0.0, 0.0)),
    EpisodeAck(episode='web-1', action='stop', status='saved', frames=120, reason=''),
    Replay(episode='web-1', poses=((0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),), gripper=(0.04,),
           valid=(True,), dt=0.033),
    Model(version='v3'), Model(version=None),
    Error(code='stale_frame', message='seq 3 is not above 4', seq=3),
]


def test_the_pages_msgpack_speaks_the_protocol_both_ways(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor) -> None:
    port = free_port()
    with running_bridge(ros_context, executor, port), \
            open_page(browser, page_url(port, TOKEN)) as page:
        _wait_synced(page)
        unsure = to_wire(SERVER_MESSAGES[3])
        encoded = page.evaluate('''() => {
            const out = {};
            const messages = window.robopocket.clientMessages();
            for (const [type, message] of Object.entries(messages)) {
                out[type] = Array.from(window.robopocket.codec.encode(message));
            }
            return out;
        }''')
        decoded = [page.evaluate('bytes => window.robopocket.decodeServer(bytes)',
                                 list(encode(m))) for m in SERVER_MESSAGES]
        garbage = [page.evaluate('bytes => window.robopocket.decodeServer(bytes)', bad)
                   for bad in ([0xc1], list(msgpack.packb([1, 2])),
                               list(msgpack.packb({'type': 'teleport'})),
                               list(msgpack.packb({'type': 'ping', 'id': 'x'})),
                               list(msgpack.packb({**unsure, 'spread': [0.03]})),
                               list(msgpack.packb({**unsure, 'spread': [0.0, -0.03]})),
                               list(msgpack.packb({**unsure,
                                                   'gripper_disagreement': [0.0, 1.5]})))]
        assert status(page)['connected']
    assert set(encoded) == {'hello', 'pong', 'frame', 'episode', 'intervene', 'robot_base'}
    for type_, data in encoded.items():
        raw = msgpack.unpackb(bytes(data), raw=False)
        assert raw['type'] == type_
        message = parse_client(unpack(bytes(data)))
        assert message.type == type_
        if type_ == 'frame':
            assert isinstance(raw['stamp_ns'], int)
            assert raw.get('image') is None or raw['image'][:3] == b'\xff\xd8\xff'
        if type_ == 'pong':
            assert isinstance(raw['server_ns'], int)
    for message, result in zip(SERVER_MESSAGES, decoded, strict=True):
        assert result['ok'] and result['type'] == message.type, result
        expected = to_wire(message)
        got = result['value']
        for key, value in expected.items():
            if isinstance(value, int) and not isinstance(value, bool) and value > 2**53:
                assert got[key] == str(value), key          # exact: BigInt, as a string
            elif key in ('poses', 'joints') and value is not None:
                assert np.allclose(got[key], value), key
            else:
                assert got[key] == pytest.approx(value), key
    assert [r['ok'] for r in garbage] == [False] * 7


def test_a_dropped_connection_loses_the_take_and_reconnects_with_backoff(
        browser: Browser, ros_context: Context, executor: SingleThreadedExecutor,
        tmp_path: Path) -> None:
    data, port = tmp_path / 'data', free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    try:
        with ExitStack() as first_bridge, ExitStack() as browsing:
            first_bridge.enter_context(running_bridge(ros_context, executor, port))
            page = browsing.enter_context(open_page(browser, page_url(port, TOKEN)))
            _wait_synced(page)
            page.click('#record-demo')
            episode = wait_status(page, lambda s: s['recording'] is not None,
                                  'the take to record')['recording']
            page.wait_for_timeout(300)
            first_bridge.close()                          # the bridge goes away mid-take
            lost = wait_status(page, lambda s: not s['connected'], 'the drop')
            assert lost['lost_take'] == episode and lost['recording'] is None
            assert episode in page.locator('#message').inner_text()
            assert page.locator('#validity').inner_text() == 'unknown (not connected)'
            assert page.evaluate("['valid', 'invalid'].some("
                                 "(c) => document.body.classList.contains(c))") is False
            wait_until(lambda: 'reconnecting in' in page.locator('#connection').inner_text(),
                       5.0, 'the page to say it reconnects')
            with running_bridge(ros_context, executor, port):
                back = wait_status(page, lambda s: s['connected'] and s['synced'],
                                   'the page to reconnect', 30.0)
        assert back['reconnects'] >= 1 and back['recording'] is None
        wait_until(lambda: len(DataRoot(data).episodes()) == 1, 10.0,
                   'the writer to close the lost take')
    finally:
        writer.destroy_node()
    with EpisodeReader(DataRoot(data).episodes()[0]) as reader:
        assert (reader.meta.client_episode, reader.meta.status) == (episode, 'incomplete')
