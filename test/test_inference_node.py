"""The inference node over real DDS (in-process), and end to end with bridge and phone client."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import pytest
import torch
from bridge_rig import Collector, phone, running_bridge
from conftest import free_port, spinning, wait_until
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from policy_helpers import (
    goal_checkpoint,
    tiny_image_config,
    tiny_image_normalizer,
    tiny_model,
)
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, CompressedImage, JointState
from std_msgs.msg import Header, String, UInt8MultiArray
from visualization_msgs.msg import MarkerArray

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.events import EpisodeEvent
from robopocket_ros.domain.observation import decode_jpeg, encode_jpeg
from robopocket_ros.domain.trajectory import ForesightMeta
from robopocket_ros.geometry import matrix_from_pose7, world_to_arkit
from robopocket_ros.msg_adapters.camera import camera_info_to_msg
from robopocket_ros.msg_adapters.events import event_to_msg
from robopocket_ros.msg_adapters.extras import extras_to_msg
from robopocket_ros.msg_adapters.gripper import gripper_to_msg
from robopocket_ros.msg_adapters.image import compressed_to_msg
from robopocket_ros.msg_adapters.model import checkpoint_to_msg
from robopocket_ros.msg_adapters.pose import pose_stamped_to_msg
from robopocket_ros.msg_adapters.time import from_time_msg
from robopocket_ros.msg_adapters.trajectory import foresight_meta_from_msg
from robopocket_ros.nodes.inference import InferenceNode
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED, STREAM_PUB, STREAM_SUB
from robopocket_ros.policy import Checkpoint
from robopocket_ros.wire.decode import jpeg_of, pose_of

DEVICE = 'pocket_left'
S = 1_000_000_000
FRAME_DT = 50_000_000  # 20 Hz frames: 16 frames per exec horizon of 0.8 s
CAMERA_MODEL = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0,
                           (0.1, 0.01, 0.0, 0.0))
JPEG = encode_jpeg(np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8))


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


def _checkpoint(version: str, seed: int = 0) -> bytes:
    cfg = tiny_image_config()
    return Checkpoint(cfg, tiny_image_normalizer(), tiny_model(cfg, seed).state_dict(),
                      version).to_bytes(include_training=False)


@pytest.fixture
def ckpt_v1(tmp_path: FsPath) -> FsPath:
    path = tmp_path / 'v1.ckpt'
    path.write_bytes(_checkpoint('v1'))
    return path


class FakePhoneTopics:
    """Publishes what the bridge publishes for one device; records what inference answers."""

    def __init__(self, context: Context, executor: Executor, device: str = DEVICE) -> None:
        self.node = Node(f'fake_{device}', context=context)
        executor.add_node(self.node)
        self.device = device
        t = f'/{device}/'
        n = self.node
        self.pose_pub = n.create_publisher(PoseStamped, t + 'tcp_pose', STREAM_PUB)
        self.grip_pub = n.create_publisher(JointState, t + 'gripper', STREAM_PUB)
        self.image_pub = n.create_publisher(CompressedImage, t + 'camera/image/compressed',
                                            STREAM_PUB)
        self.episode_pub = n.create_publisher(String, t + 'episode', EVENTS)
        self.intervene_pub = n.create_publisher(Header, t + 'intervene', EVENTS)
        self.ckpt_pub = n.create_publisher(UInt8MultiArray, '/model/checkpoint', LATCHED)
        self.metas: list[ForesightMeta] = []
        self.paths: list[Path] = []
        self.markers: list[MarkerArray] = []
        self.versions: list[dict[str, Any]] = []
        self.raw_metas: list[dict[str, Any]] = []
        self.uncertainties: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        n.create_subscription(String, t + 'foresight/meta', self._meta, EVENTS)
        n.create_subscription(String, t + 'foresight/uncertainty',
                              lambda m: self.uncertainties.append(json.loads(m.data)), EVENTS)
        n.create_subscription(Path, t + 'foresight/path', self._path, EVENTS)
        n.create_subscription(MarkerArray, t + 'foresight/markers', self.markers.append, EVENTS)
        n.create_subscription(String, '/model/version',
                              lambda m: self.versions.append(json.loads(m.data)), LATCHED)
        self.stamp = 10 * S
        self.frames: list[int] = []

    def _meta(self, msg: String) -> None:
        with self._lock:
            self.metas.append(foresight_meta_from_msg(msg))
            self.raw_metas.append(json.loads(msg.data))

    def _path(self, msg: Path) -> None:
        with self._lock:
            self.paths.append(msg)

    def frame(self, x: float = 0.0) -> int:
        """Publish one frame (pose, gripper, image with one stamp); returns its stamp."""
        self.stamp += FRAME_DT
        pose = np.eye(4)
        pose[:3, 3] = (x, 0.2, 0.1)
        self.pose_pub.publish(pose_stamped_to_msg(pose, self.stamp, 'world'))
        self.grip_pub.publish(gripper_to_msg(0.04, self.stamp))
        self.image_pub.publish(compressed_to_msg(JPEG, self.stamp, f'{self.device}/camera'))
        self.frames.append(self.stamp)
        return self.stamp

    def start_episode(self) -> None:
        self.episode_pub.publish(event_to_msg(EpisodeEvent('start', 'ep1', self.device,
                                                           self.stamp)))

    def intervene(self) -> None:
        self.intervene_pub.publish(Header(frame_id=self.device))

    def publish_checkpoint(self, data: bytes) -> None:
        self.ckpt_pub.publish(checkpoint_to_msg(data))


@contextmanager
def inference_node(context: Context, executor: Executor, **params: Any
                   ) -> Iterator[InferenceNode]:
    """The inference node; ``policy``, ``reach_distance_m`` and ``query_outside_episodes``
    are its ``rules.*`` parameters."""
    defaults: dict[str, Any] = {'device': 'cpu', 'discovery_period_s': 0.1,
                                'backend': 'eager'}  # openvino: test_policy_backend.py
    rules = {'policy', 'reach_distance_m', 'query_outside_episodes'}
    node = InferenceNode(context=context, parameter_overrides=[
        Parameter(f'rules.{k}' if k in rules else k, value=v)
        for k, v in {**defaults, **params}.items()])
    executor.add_node(node)
    try:
        yield node
    finally:
        executor.remove_node(node)
        node.destroy_node()


def _stream_until(fake: FakePhoneTopics, predicate: Any, what: str, timeout: float = 20.0,
                  x: float = 0.0) -> None:
    """Publish frames every 20 ms of wall time until ``predicate()``."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f'timed out after {timeout:.0f} s waiting for {what}')
        fake.frame(x)
        time.sleep(0.02)


def test_frames_in_give_foresight_of_16_world_waypoints_for_the_first_frame_of_an_episode(
        ros_context: Context, executor: Executor, ckpt_v1: FsPath) -> None:
    fake = FakePhoneTopics(ros_context, executor)
    with inference_node(ros_context, executor, checkpoint=str(ckpt_v1),
                        query_outside_episodes=False, policy='time') as node, \
            spinning(executor):
        wait_until(lambda: node.server.version == 'v1' and DEVICE in node.devices, 20.0,
                   'model loaded and device discovered')
        fake.frame()
        wait_until(lambda: node.devices[DEVICE].session.latest is not None, 10.0, 'a frame')
        fake.start_episode()
        wait_until(lambda: node.devices[DEVICE].session.episode is not None, 10.0, 'start')
        first = fake.frame()
        wait_until(lambda: fake.metas and fake.paths and fake.markers, 20.0, 'foresight')
    meta, path = fake.metas[0], fake.paths[0]
    assert (meta.query, meta.stamp_ns) == (0, first)
    assert from_time_msg(path.header.stamp) == first  # the key it shares with its meta
    assert meta.model_version == 'v1'
    assert meta.extra['trigger'] == 'start'
    assert (meta.dt, meta.exec_horizon, len(meta.widths)) == (0.1, 8, 16)
    assert path.header.frame_id == 'world'
    assert len(path.poses) == 16
    stamps = [from_time_msg(p.header.stamp) for p in path.poses]
    assert stamps == [first + (i + 1) * 100_000_000 for i in range(16)]
    assert len(fake.markers[0].markers) == 18  # DELETEALL, 16 coins, line


def test_k_sampled_plans_publish_the_medoid_their_spread_and_foresight_uncertainty(
        ros_context: Context, executor: Executor, ckpt_v1: FsPath) -> None:
    fake = FakePhoneTopics(ros_context, executor)
    with inference_node(ros_context, executor, checkpoint=str(ckpt_v1), policy='time',
                        samples=4, seed=3) as node, spinning(executor):
        wait_until(lambda: node.server.version == 'v1' and DEVICE in node.devices, 20.0,
                   'ready')
        _stream_until(fake, lambda: fake.metas and fake.paths and fake.markers
                      and fake.uncertainties, 'a foresight with its uncertainty')
    meta, path, unsure = fake.metas[0], fake.paths[0], fake.uncertainties[0]
    assert meta.spread is not None and meta.gripper_disagreement is not None
    assert len(meta.spread) == len(meta.gripper_disagreement) == 16
    assert max(meta.spread) > 0
    assert meta.samples is not None and len(meta.samples) == 4
    shown = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                      for p in path.poses])
    gaps = [np.abs(np.array(plan)[:, :3] - shown).max() for plan in meta.samples]
    assert min(gaps) < 1e-9 and max(gaps) > 1e-4   # the path is one of the 4 sampled plans
    assert {k: unsure[k] for k in ('device', 'query', 'stamp_ns', 'model_version',
                                   'samples')} == {
        'device': DEVICE, 'query': meta.query, 'stamp_ns': meta.stamp_ns,
        'model_version': 'v1', 'samples': 4}
    assert unsure['spread'] == meta.spread
    assert unsure['gripper_disagreement'] == meta.gripper_disagreement
    assert unsure['max_spread'] == pytest.approx(max(meta.spread))
    coins = fake.markers[0].markers[1:17]
    assert [c.scale.x for c in coins] == pytest.approx(
        [min(0.02 + 2 * v, 0.1) for v in meta.spread], abs=1e-6)


def test_with_one_sample_the_meta_and_markers_are_as_before_and_no_uncertainty_is_sent(
        ros_context: Context, executor: Executor, ckpt_v1: FsPath) -> None:
    fake = FakePhoneTopics(ros_context, executor)
    with inference_node(ros_context, executor, checkpoint=str(ckpt_v1), policy='time',
                        samples=1) as node, spinning(executor):
        wait_until(lambda: node.server.version == 'v1' and DEVICE in node.devices, 20.0,
                   'ready')
        _stream_until(fake, lambda: len(fake.metas) >= 2 and len(fake.markers) >= 2,
                      'two foresights')
    assert set(fake.raw_metas[0]) == {'query', 'stamp_ns', 'model_version', 'widths', 'dt',
                                      'exec_horizon', 'server_latency_ms', 'extra'}
    assert fake.uncertainties == []
    assert {c.scale.x for c in fake.markers[0].markers[1:17]} == {0.02}


def test_intervene_triggers_a_new_query_from_the_latest_frame_at_once(
        ros_context: Context, executor: Executor, ckpt_v1: FsPath) -> None:
    fake = FakePhoneTopics(ros_context, executor)
    # pose rule with a 0 m reach: the horizon never fires, only the button can
    with inference_node(ros_context, executor, checkpoint=str(ckpt_v1),
                        policy='pose', reach_distance_m=0.0) as node, \
            spinning(executor):
        wait_until(lambda: node.server.version == 'v1' and DEVICE in node.devices, 20.0,
                   'ready')
        _stream_until(fake, lambda: fake.metas, 'first foresight')
        last = fake.frame()
        wait_until(lambda: node.devices[DEVICE].session.latest.stamp_ns == last, 10.0,
                   'frame seen')
        fake.intervene()
        wait_until(lambda: len(fake.metas) == 2, 20.0, 'intervene foresight')
    assert fake.metas[1].extra['trigger'] == 'intervene'
    assert fake.metas[1].stamp_ns == last
    assert fake.metas[1].query == 1


def test_a_checkpoint_published_mid_stream_is_swapped_in_without_losing_a_query(
        ros_context: Context, executor: Executor, ckpt_v1: FsPath) -> None:
    fake = FakePhoneTopics(ros_context, executor)
    with inference_node(ros_context, executor, checkpoint=str(ckpt_v1),
                        policy='time') as node, spinning(executor):
        wait_until(lambda: node.server.version == 'v1' and DEVICE in node.devices, 20.0,
                   'ready')
        _stream_until(fake, lambda: len(fake.metas) >= 2, 'two v1 foresights')
        fake.publish_checkpoint(_checkpoint('v2', seed=1))
        _stream_until(fake, lambda: any(m.model_version == 'v2' for m in fake.metas),
                      'a v2 foresight')
        wait_until(lambda: len(fake.paths) == len(fake.metas), 10.0, 'the last path')
    queries = [m.query for m in fake.metas]
    assert queries == list(range(len(queries)))
    versions = [m.model_version for m in fake.metas]
    first_v2 = versions.index('v2')
    assert versions == ['v1'] * first_v2 + ['v2'] * (len(versions) - first_v2)
    assert {'version': 'v2', 'previous': 'v1', 'rejected': None} in fake.versions
    assert [m.extra['trigger'] for m in fake.metas[1:]] == ['horizon'] * (len(queries) - 1)


def test_a_corrupted_checkpoint_is_rejected_and_the_old_version_keeps_serving(
        ros_context: Context, executor: Executor, ckpt_v1: FsPath) -> None:
    fake = FakePhoneTopics(ros_context, executor)
    bad = bytearray(_checkpoint('v2', seed=1))
    bad[len(bad) // 2] ^= 0x01
    with inference_node(ros_context, executor, checkpoint=str(ckpt_v1),
                        policy='time') as node, spinning(executor):
        wait_until(lambda: node.server.version == 'v1' and DEVICE in node.devices, 20.0,
                   'ready')
        fake.publish_checkpoint(bytes(bad))
        wait_until(lambda: any(v['rejected'] for v in fake.versions), 20.0, 'rejection')
        _stream_until(fake, lambda: fake.metas, 'a foresight after the rejection')
    rejected = next(v for v in fake.versions if v['rejected'])
    assert rejected['version'] == 'v1'
    assert 'sha256 mismatch' in rejected['rejected']
    assert fake.metas[0].model_version == 'v1'
    assert node.server.version == 'v1'


def test_without_a_checkpoint_it_waits_with_version_null_then_serves_the_first_model(
        ros_context: Context, executor: Executor) -> None:
    fake = FakePhoneTopics(ros_context, executor)
    with inference_node(ros_context, executor) as node, spinning(executor):
        wait_until(lambda: fake.versions, 20.0, 'latched /model/version')
        assert fake.versions[0] == {'version': None, 'previous': None, 'rejected': None}
        wait_until(lambda: DEVICE in node.devices, 20.0, 'device discovered')
        for _ in range(5):
            fake.frame()
        wait_until(lambda: node.devices[DEVICE].session.latest is not None, 10.0, 'frames')
        assert fake.metas == []
        fake.publish_checkpoint(_checkpoint('v1'))
        _stream_until(fake, lambda: fake.metas, 'foresight from the first model')
    assert fake.metas[0].model_version == 'v1'
    assert fake.metas[0].extra['trigger'] == 'start'
    assert {'version': 'v1', 'previous': None, 'rejected': None} in fake.versions


# -- end to end: phone client → bridge → inference → bridge → phone ---------------------------

CAMERA_POSE = (0.1, 1.3, -0.4, 0.0, 0.0, 0.0, 1.0)


def test_phone_through_the_bridge_gets_foresight_in_arkit_world_intervenes_and_sees_new_model(
        ros_context: Context, executor: Executor, ckpt_v1: FsPath) -> None:
    port = free_port()
    col = Collector(ros_context, executor)
    poses = col.watch(f'/{DEVICE}/tcp_pose', PoseStamped)
    paths = col.watch(f'/{DEVICE}/foresight/path', Path)
    metas = col.watch(f'/{DEVICE}/foresight/meta', String)
    ckpt_pub = col.node.create_publisher(UInt8MultiArray, '/model/checkpoint', LATCHED)
    with inference_node(ros_context, executor, checkpoint=str(ckpt_v1), policy='pose',
                        reach_distance_m=0.0) as node, \
            running_bridge(ros_context, executor, port):
        wait_until(lambda: node.server.version == 'v1', 20.0, 'model loaded')

        async def go() -> tuple[list[Any], list[Any], str | None]:
            async with phone(port) as p:
                sent = []
                for _ in range(400):
                    sent.append(await p.send_frame(CAMERA_POSE, gripper_width=0.03,
                                                   image=JPEG))
                    if not p.foresight.empty():
                        break
                    await asyncio.sleep(0.03)
                got = [await asyncio.wait_for(p.foresight.get(), 20.0)]
                await asyncio.sleep(0.3)  # let the last frame reach inference
                await p.intervene()   # no frames follow: only the button can fire now
                got.append(await asyncio.wait_for(p.foresight.get(), 20.0))
                ckpt_pub.publish(checkpoint_to_msg(_checkpoint('v2', seed=1)))
                model = await asyncio.wait_for(p.model.get(), 20.0)
                while model.version != 'v2':
                    model = await asyncio.wait_for(p.model.get(), 20.0)
                await p.intervene()
                got.append(await asyncio.wait_for(p.foresight.get(), 20.0))
                return got, sent, p.model_version
        foresights, sent, phone_version = asyncio.run(go())
        wait_until(lambda: len(paths) >= 3 and len(metas) >= 3, 10.0, 'foresight over DDS')
    first, intervened, after_swap = foresights
    meta = [foresight_meta_from_msg(m) for m in metas]
    assert [f.query for f in foresights] == [m.query for m in meta[:3]] == [0, 1, 2]
    assert [f.model_version for f in foresights] == ['v1', 'v1', 'v2']
    assert phone_version == 'v2'
    assert [m.extra['trigger'] for m in meta[:3]] == ['start', 'intervene', 'intervene']
    assert len(first.poses) == 16 and len(first.gripper) == 16
    world = np.stack([pose_of(p)[0] for p in paths[0].poses])
    np.testing.assert_allclose(np.stack([matrix_from_pose7(p) for p in first.poses]),
                               world_to_arkit(world), atol=1e-6)
    stamps = [pose_of(p)[1] for p in poses]
    assert meta[0].stamp_ns == stamps[0]  # predicted from the phone's first frame
    assert meta[1].stamp_ns == stamps[-1]  # the button: the latest frame
    assert [from_time_msg(p.header.stamp) for p in paths[:3]] == [m.stamp_ns for m in meta[:3]]
    assert first.frame_seq == sent[0].seq  # the bridge maps stamp_ns back to the phone seq
    assert intervened.frame_seq == sent[len(stamps) - 1].seq
    assert after_swap.frame_seq == intervened.frame_seq


def test_a_low_dim_policy_over_extras_serves_frames_that_carry_no_image(
        ros_context: Context, executor: Executor, tmp_path: FsPath) -> None:
    path = tmp_path / 'goal.ckpt'
    goal_checkpoint('goal-v1').save(path)
    fake = FakePhoneTopics(ros_context, executor)
    goal_pub = fake.node.create_publisher(JointState, f'/{DEVICE}/extras/goal',
                                          STREAM_PUB)
    with inference_node(ros_context, executor, checkpoint=str(path)) as node, \
            spinning(executor):
        goal_pub.publish(extras_to_msg([0.05, -0.02, 0.01], fake.stamp, 'goal'))
        wait_until(lambda: node.server.version == 'goal-v1' and DEVICE in node.devices
                   and 'goal' in node.devices[DEVICE].intake.extras, 20.0,
                   'model and extras topic')

        def pose_only() -> None:
            fake.stamp += FRAME_DT
            goal_pub.publish(extras_to_msg([0.05, -0.02, 0.01], fake.stamp, 'goal'))
            fake.pose_pub.publish(pose_stamped_to_msg(np.eye(4), fake.stamp, 'world'))
            fake.grip_pub.publish(gripper_to_msg(0.04, fake.stamp))

        deadline = time.monotonic() + 20.0
        while not fake.metas and time.monotonic() < deadline:
            pose_only()
            time.sleep(0.02)
    assert fake.metas, 'no foresight for image-free frames'
    assert fake.metas[0].model_version == 'goal-v1'
    assert node.devices[DEVICE].session.join.need_image is False
    assert node.devices[DEVICE].session.join.need_extras == ('goal',)


def test_overlay_is_published_when_enabled_and_the_camera_is_known(
        ros_context: Context, executor: Executor, ckpt_v1: FsPath) -> None:
    fake = FakePhoneTopics(ros_context, executor)
    info_pub = fake.node.create_publisher(CameraInfo, f'/{DEVICE}/camera/camera_info', LATCHED)
    overlays: list[CompressedImage] = []
    fake.node.create_subscription(CompressedImage, f'/{DEVICE}/camera/foresight_overlay',
                                  overlays.append, STREAM_SUB)
    info_pub.publish(camera_info_to_msg(CAMERA_MODEL, 0, f'{DEVICE}/camera_optical'))
    with inference_node(ros_context, executor, checkpoint=str(ckpt_v1),
                        publish_overlay=True) as node, spinning(executor):
        wait_until(lambda: node.server.version == 'v1' and DEVICE in node.devices, 20.0,
                   'ready')
        wait_until(lambda: node.devices[DEVICE].camera is not None, 20.0, 'camera info')
        _stream_until(fake, lambda: overlays, 'an overlay')
    image = decode_jpeg(jpeg_of(overlays[0])[0])
    assert image.shape == (48, 64, 3)
    assert overlays[0].header.frame_id == f'{DEVICE}/camera_optical'
    assert from_time_msg(overlays[0].header.stamp) == fake.metas[0].stamp_ns


def _nan_checkpoint(version: str) -> bytes:
    """A checkpoint whose hash is right but one weight is NaN (a diverged training)."""
    cfg = tiny_image_config()
    state = tiny_model(cfg, 1).state_dict()
    name = next(k for k, v in state.items() if v.is_floating_point() and v.ndim > 1)
    state[name] = torch.full_like(state[name], float('nan'))
    return Checkpoint(cfg, tiny_image_normalizer(), state, version).to_bytes(False)


def _huge_checkpoint(version: str) -> bytes:
    """Finite weights whose prediction overflows: only the probe prediction catches it."""
    cfg = tiny_image_config()
    state = {k: v * 1e30 if v.is_floating_point() else v
             for k, v in tiny_model(cfg, 1).state_dict().items()}
    return Checkpoint(cfg, tiny_image_normalizer(), state, version).to_bytes(False)


def _extras_checkpoint(version: str) -> bytes:
    """A whole checkpoint of a policy observing an extras stream the phone does not send."""
    return goal_checkpoint(version).to_bytes(False)


@pytest.mark.parametrize(('make', 'reason'), [
    (_nan_checkpoint, 'not finite'),
    (_huge_checkpoint, 'prediction from a zero observation is not finite'),
    (_extras_checkpoint, f'{DEVICE} lacks extras/goal'),
], ids=['nan-weights', 'overflowing-weights', 'unsent-extras'])
def test_a_checkpoint_that_passes_the_hash_but_cannot_serve_is_rejected_and_v1_kept(
        ros_context: Context, executor: Executor, ckpt_v1: FsPath, make: Any,
        reason: str) -> None:
    fake = FakePhoneTopics(ros_context, executor)
    with inference_node(ros_context, executor, checkpoint=str(ckpt_v1),
                        policy='time') as node, spinning(executor):
        wait_until(lambda: node.server.version == 'v1' and DEVICE in node.devices, 20.0,
                   'ready')
        _stream_until(fake, lambda: fake.metas, 'a v1 foresight')
        fake.publish_checkpoint(make('v2'))
        _stream_until(fake, lambda: any(v['rejected'] for v in fake.versions), 'rejection')
        served = len(fake.metas)
        _stream_until(fake, lambda: len(fake.metas) > served, 'a foresight after it')
    rejected = next(v for v in fake.versions if v['rejected'])
    assert rejected['version'] == 'v1'
    assert reason in rejected['rejected']
    assert all(v['version'] != 'v2' for v in fake.versions)
    assert {m.model_version for m in fake.metas} == {'v1'}
    assert node.server.version == 'v1'
    assert node.devices[DEVICE].session.join.need_extras == ()


def test_a_model_taking_another_extras_length_than_the_phone_sends_is_rejected(
        ros_context: Context, executor: Executor, tmp_path: FsPath) -> None:
    path = tmp_path / 'goal.ckpt'
    goal_checkpoint('goal-v1').save(path)
    fake = FakePhoneTopics(ros_context, executor)
    goal_pub = fake.node.create_publisher(JointState, f'/{DEVICE}/extras/goal', STREAM_PUB)

    def frame() -> None:
        fake.stamp += FRAME_DT
        goal_pub.publish(extras_to_msg([0.05, -0.02, 0.01], fake.stamp, 'goal'))
        fake.pose_pub.publish(pose_stamped_to_msg(np.eye(4), fake.stamp, 'world'))
        fake.grip_pub.publish(gripper_to_msg(0.04, fake.stamp))

    def stream_until(predicate: Any, what: str) -> None:
        deadline = time.monotonic() + 20.0
        while not predicate():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            frame()
            time.sleep(0.02)

    with inference_node(ros_context, executor, checkpoint=str(path)) as node, \
            spinning(executor):
        wait_until(lambda: node.server.version == 'goal-v1' and DEVICE in node.devices,
                   20.0, 'model and device')
        stream_until(lambda: fake.metas, 'a goal-v1 foresight')
        fake.publish_checkpoint(goal_checkpoint('goal-v2', goal_dim=4).to_bytes(False))
        stream_until(lambda: any(v['rejected'] for v in fake.versions), 'rejection')
        served = len(fake.metas)
        stream_until(lambda: len(fake.metas) > served, 'a foresight after it')
    rejected = next(v for v in fake.versions if v['rejected'])
    assert rejected['version'] == 'goal-v1'
    assert 'extras/goal of 4 values (it sends 3)' in rejected['rejected']
    assert {m.model_version for m in fake.metas} == {'goal-v1'}
