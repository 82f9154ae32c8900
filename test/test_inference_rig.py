"""The rig query (docs/policy.md, *The rig query*): two phones of one rig through the real
bridge into an in-process inference node serving a bimanual policy; and live/bag
observation parity for a rig episode recorded through the real bridge and writer (with and
without the rig's world alignment) and replayed with bag_replay."""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from bridge_rig import Collector, phone, running_bridge
from conftest import free_port, spinning, wait_until
from dataset_helpers import bag_dirs
from geometry_msgs.msg import TransformStamped
from policy_helpers import tiny_image_config, tiny_image_normalizer, tiny_model
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import String
from writer_rig import AlignmentPublisher, writer_node

from robopocket_ros.dataset import EpisodeReader
from robopocket_ros.dataset.reading.pairing import paired_rig_frames, rig_alignments
from robopocket_ros.domain.actions import decode_actions
from robopocket_ros.domain.events import Arm
from robopocket_ros.domain.observation import (
    Observation,
    ObservationSpec,
    TimedFrame,
    build_observation,
    encode_jpeg,
)
from robopocket_ros.domain.trajectory import ForesightMeta
from robopocket_ros.geometry import matrix_from_pose7, world_to_arkit
from robopocket_ros.inference import QueryResult, RigPairing
from robopocket_ros.msg_adapters.transform import transform_stamped_to_msg
from robopocket_ros.nodes.bag_replay import BagReplayNode
from robopocket_ros.nodes.inference import InferenceNode
from robopocket_ros.nodes.kit.qos import LATCHED
from robopocket_ros.nodes.phone_bridge import PhoneBridgeNode
from robopocket_ros.phone import PhoneClient
from robopocket_ros.policy import Checkpoint, Normalizer
from robopocket_ros.protocol import Foresight, Frame, Pose7
from robopocket_ros.rig.world import frame_in_world, rig_in_left_world
from robopocket_ros.wire import topics

LEFT, RIGHT, RIG = 'pocket_left', 'pocket_right', 'bench'
SPEC = ObservationSpec(image_size=32, arms=('left', 'right'))
SPEC_LOW = ObservationSpec(image_size=None, arms=('left', 'right'))
RNG = np.random.default_rng(7)
JPEGS = [encode_jpeg(RNG.integers(0, 256, (48, 64, 3), dtype=np.uint8)) for _ in range(4)]
RIGHT_IN_LEFT = matrix_from_pose7([0.8, -0.4, 0.1, 0.0, 0.0, 0.7071067811865476,
                                   0.7071067811865476])
"""The right phone's world in the left phone's: 90° about z and 0.9 m away."""
BASES: dict[str, Pose7] = {LEFT: (0.3, 0.0, -0.5, 0.0, 0.0, 0.0, 1.0),
                           RIGHT: (-0.3, 0.0, -0.5, 0.0, 0.0, 0.0, 1.0)}
STREAMS = (topics.EPISODE, topics.TCP_POSE, topics.GRIPPER, topics.IMAGE, topics.ROBOT_BASE)


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


def _bimanual_checkpoint(path: Path, version: str, **changes: Any) -> Path:
    """An untrained tiny bimanual policy: both 32 px cameras, 29 low-dim values, 20 actions."""
    cfg = tiny_image_config(observation=SPEC, action_dim=20, **changes)
    # per arm: ±10 cm, a 6-D rotation near the identity (never degenerate), widths 0–0.085 m
    arm_lo = np.r_[np.full(3, -0.1), 0.9, -0.1, -0.1, -0.1, 0.9, -0.1, 0.0]
    lo = np.r_[arm_lo, arm_lo]
    hi = lo + np.r_[np.full(3, 0.2), np.full(6, 0.2), 0.085, np.full(3, 0.2), np.full(6, 0.2),
                    0.085]
    norm = Normalizer.fit(lo, hi, np.zeros(cfg.low_dim_size), np.ones(cfg.low_dim_size))
    Checkpoint(cfg, norm, tiny_model(cfg).state_dict(), version).save(path)
    return path


def _single_checkpoint(path: Path, version: str) -> Path:
    cfg = tiny_image_config()
    Checkpoint(cfg, tiny_image_normalizer(), tiny_model(cfg).state_dict(), version).save(path)
    return path


@contextmanager
def inference_node(context: Context, executor: SingleThreadedExecutor, checkpoint: Path,
                   **params: Any) -> Iterator[InferenceNode]:
    values = {'device': 'cpu', 'backend': 'eager', 'discovery_period_s': 0.1,
              'checkpoint': str(checkpoint), 'rules.policy': 'time', **params}
    node = InferenceNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in values.items()])
    executor.add_node(node)
    try:
        yield node
    finally:
        executor.remove_node(node)
        node.destroy_node()


async def _connect(port: int, device: str, arm: Arm) -> PhoneClient:
    p = phone(port, device=device, rig=RIG, arm=arm)
    await p.connect()
    return p


async def _frames(phones: list[PhoneClient], count: int, start: int = 0,
                  sent: dict[str, list[Frame]] | None = None) -> None:
    """``count`` frames from every phone, captured at the same instants, 30 ms apart (kept
    in ``sent`` by device); the poses and grippers move, the images change."""
    for i in range(start, start + count):
        for k, p in enumerate(phones):
            x = 0.01 * (i % 100) + 0.2 * k
            frame = await p.send_frame((x, 1.2 - 0.3 * k, -0.4, 0.0, 0.0, 0.0, 1.0),
                                       gripper_width=0.02 + 0.001 * (i % 40) + 0.01 * k,
                                       image=JPEGS[(i + k) % len(JPEGS)], stamp_ns=p.now_ns())
            if sent is not None:
                sent.setdefault(p.hello.device, []).append(frame)
        await asyncio.sleep(0.03)


def _drain(queue: asyncio.Queue[Foresight]) -> list[Foresight]:
    out = []
    while not queue.empty():
        out.append(queue.get_nowait())
    return out


def _poses(foresight: Foresight) -> np.ndarray:
    return np.stack([matrix_from_pose7(p) for p in foresight.poses])


# -- the core: pairing a fired left frame with the right arm's, one world --------------------

MS = 1_000_000


def _at(stamp_ns: int, x: float = 0.0) -> TimedFrame:
    return TimedFrame(stamp_ns, matrix_from_pose7([x, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]), 0.04)


def test_a_fired_left_frame_waits_for_the_right_arm_to_reach_it_then_takes_the_nearest() -> None:
    pairing = RigPairing()
    assert pairing.on_right(_at(100 * MS)) is None               # nothing waits
    assert pairing.on_left(_at(110 * MS), 'start') is None        # the nearest is not known yet
    assert pairing.on_left(_at(140 * MS), 'horizon') is None      # waits behind it
    assert pairing.on_right(_at(108 * MS)) is None                # still before 110 ms
    got = pairing.on_right(_at(113 * MS))
    assert got is not None and got.trigger == 'start' and got.reason == ''
    assert (got.left.stamp_ns, got.right and got.right.stamp_ns) == (110 * MS, 108 * MS)
    tie = pairing.on_left(_at(110_500_000), 'horizon')            # 108 and 113: a tie
    assert tie is not None and tie.right is not None and tie.right.stamp_ns == 108 * MS


def test_a_pair_farther_than_50_ms_or_a_silent_right_arm_gives_no_query_but_a_reason() -> None:
    pairing = RigPairing()
    pairing.on_right(_at(100 * MS))
    far = pairing.on_left(_at(30 * MS), 'start')
    assert far is not None and far.right is None and far.trigger == 'start'
    assert far.reason == ("the right arm's frame nearest to the left's is +70.0 ms from it, "
                          'more than 50 ms')
    late = RigPairing()
    late.on_right(_at(100 * MS))
    assert late.on_left(_at(200 * MS), 'start') is None           # the right arm may catch up
    assert late.on_left(_at(240 * MS), None) is None
    gave_up = late.on_left(_at(251 * MS), None)                   # 51 ms of left frames later
    assert gave_up is not None and gave_up.right is None
    assert gave_up.reason.startswith("the right arm's frame nearest to the left's is -100.0 ms")
    assert RigPairing().on_left(_at(0), 'start') is None
    alone = RigPairing()
    alone.on_left(_at(0), 'start')
    none = alone.on_left(_at(60 * MS), 'start')
    assert none is not None and none.reason == 'no frame of the right arm yet'


def test_an_intervene_takes_the_place_of_a_waiting_left_frame() -> None:
    pairing = RigPairing()
    pairing.on_right(_at(100 * MS))
    assert pairing.on_left(_at(110 * MS), 'horizon') is None
    assert pairing.on_left(_at(120 * MS), 'intervene') is None
    got = pairing.on_right(_at(121 * MS))
    assert got is not None and got.trigger == 'intervene' and got.left.stamp_ns == 120 * MS


def test_rig_frames_in_the_left_world_map_the_right_arm_and_its_robot_base_only() -> None:
    left, right = _at(0, 0.1), _at(0, 0.2)
    base = matrix_from_pose7([0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 1.0])
    frames, refs = rig_in_left_world({'left': left, 'right': right},
                                     {'left': base, 'right': base}, RIGHT_IN_LEFT)
    assert frames['left'] is left and refs['left'] is base
    np.testing.assert_allclose(frames['right'].tcp_pose, RIGHT_IN_LEFT @ right.tcp_pose)
    np.testing.assert_allclose(refs['right'], RIGHT_IN_LEFT @ base)
    assert frames['right'].stamp_ns == right.stamp_ns
    shared, same = rig_in_left_world({'left': left, 'right': right}, {'left': None})
    assert shared == {'left': left, 'right': right} and same == {'left': None}
    # the right TCP seen from its own robot base does not change with the world
    ours = build_observation(SPEC_LOW, frames, refs).low_dim
    theirs = build_observation(SPEC_LOW, {'left': left, 'right': right},
                               {'left': base, 'right': base}).low_dim
    np.testing.assert_allclose(ours[9:18], theirs[9:18], atol=1e-6)
    assert not np.allclose(ours[18:27], theirs[18:27])


# -- live: two phones, one rig query ----------------------------------------------------------

def test_a_rig_query_answers_both_phones_each_in_its_own_world(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    ckpt = _bimanual_checkpoint(tmp_path / 'rig.ckpt', 'rig-v1')
    port = free_port()
    col = Collector(ros_context, executor)
    metas = {d: col.watch(topics.device_topic(d, topics.FORESIGHT_META), String)
             for d in (LEFT, RIGHT)}
    unsure = {d: col.watch(topics.device_topic(d, topics.FORESIGHT_UNCERTAINTY), String)
              for d in (LEFT, RIGHT)}
    align_pub = col.node.create_publisher(
        TransformStamped, topics.rig_topic(RIG, topics.RIG_RIGHT_IN_LEFT), LATCHED)
    align_pub.publish(transform_stamped_to_msg(RIGHT_IN_LEFT, 1, topics.device_world_frame(LEFT),
                                               topics.device_world_frame(RIGHT)))
    results: dict[int, QueryResult] = {}
    sent: dict[str, list[Frame]] = {}
    lock = threading.Lock()

    def listen(result: QueryResult) -> None:
        assert result.error == '', result.error
        with lock:
            results[result.request.query] = result

    def ready(node: InferenceNode) -> bool:
        """Both arms and the alignment heard, our foresight subscriptions matched."""
        devs = [node.devices.get(d) for d in (LEFT, RIGHT)]
        return (len(node.members) == 2 and node.rigs[RIG].alignment is not None
                and all(d is not None and d.meta_pub.get_subscription_count() >= 2
                        and d.uncertainty_pub.get_subscription_count() >= 1 for d in devs))

    with inference_node(ros_context, executor, ckpt, samples=2) as node, \
            running_bridge(ros_context, executor, port):
        node.server.add_listener(listen)
        wait_until(lambda: node.server.version == 'rig-v1', 30.0, 'model loaded')

        async def go() -> dict[str, list[Foresight]]:
            left, right = await _connect(port, LEFT, 'left'), await _connect(port, RIGHT, 'right')
            try:
                for p in (left, right):
                    await p.send_robot_base(BASES[p.hello.device])
                await asyncio.to_thread(wait_until, lambda: ready(node), 20.0,
                                        'both arms, the alignment and our subscriptions')
                got: dict[str, list[Foresight]] = {LEFT: [], RIGHT: []}
                for i in range(400):
                    await _frames([left, right], 1, start=i, sent=sent)
                    for p in (left, right):
                        got[p.hello.device] += _drain(p.foresight)
                    if min(len(g) for g in got.values()) >= 2:
                        break
                for _ in range(100):                # a query still out answers both phones
                    await asyncio.sleep(0.1)
                    for p in (left, right):
                        got[p.hello.device] += _drain(p.foresight)
                    if len(got[LEFT]) == len(got[RIGHT]):
                        break
                return got
            finally:
                await left.close()
                await right.close()

        got = asyncio.run(go())
        wait_until(lambda: all(len(m) >= len(got[d]) for d, m in metas.items()), 10.0,
                   'the metas over DDS')
    left_fs, right_fs = got[LEFT], got[RIGHT]
    assert len(left_fs) >= 2
    # One query answers both phones: the same query ids, the same model version.
    assert [f.query for f in left_fs] == [f.query for f in right_fs]
    assert {f.model_version for f in left_fs + right_fs} == {'rig-v1'}
    for lf, rf in zip(left_fs, right_fs, strict=True):
        result = results[lf.query]
        rig = result.request.rig
        assert rig is not None and rig.right_world_in_left is not None
        actions = np.asarray(result.actions, dtype=np.float64)
        assert actions.shape == (16, 20)
        # Each arm decoded by hand from its own frame's TCP, in its own phone's world.
        for fs, arm, act in ((lf, rig.left, actions[:, :10]), (rf, rig.right, actions[:, 10:])):
            poses, widths = decode_actions(arm.frame.tcp_pose, act)
            np.testing.assert_allclose(_poses(fs), world_to_arkit(poses), atol=1e-6)
            np.testing.assert_allclose(fs.gripper, np.maximum(widths, 0.0), atol=1e-6)
        # The right phone's foresight is not in the left phone's world.
        right_poses, _ = decode_actions(rig.right.frame.tcp_pose, actions[:, 10:])
        in_left = world_to_arkit(RIGHT_IN_LEFT @ right_poses)
        assert np.abs(_poses(rf)[:, :3, 3] - in_left[:, :3, 3]).max() > 0.5
        # The policy saw the right arm mapped into the left arm's world.
        left_base, right_base = rig.left.robot_base, rig.right.robot_base
        assert left_base is not None and right_base is not None
        want = build_observation(
            SPEC, {'left': rig.left.frame,
                   'right': frame_in_world(rig.right.frame, RIGHT_IN_LEFT)},
            {'left': left_base, 'right': RIGHT_IN_LEFT @ right_base})
        assert result.observation is not None
        np.testing.assert_array_equal(result.observation.low_dim, want.low_dim)
        unmapped = build_observation(SPEC, {'left': rig.left.frame, 'right': rig.right.frame},
                                     {'left': left_base, 'right': right_base})
        assert not np.allclose(result.observation.low_dim[18:27], unmapped.low_dim[18:27])
    # Each meta names its rig and partner and carries its own arm's frame stamp.
    parsed = {d: {m.query: m for m in map(lambda s: ForesightMeta.from_json(s.data), msgs)}
              for d, msgs in metas.items()}
    for f in left_fs:
        left_meta, right_meta = parsed[LEFT][f.query], parsed[RIGHT][f.query]
        rig = results[f.query].request.rig
        assert rig is not None
        assert (left_meta.rig, left_meta.partner) == (RIG, RIGHT)
        assert (right_meta.rig, right_meta.partner) == (RIG, LEFT)
        assert left_meta.stamp_ns == rig.left.frame.stamp_ns
        assert right_meta.stamp_ns == rig.right.frame.stamp_ns
        assert left_meta.spread is not None and right_meta.spread is not None
        assert left_meta.spread != right_meta.spread
    # The bridge relayed each foresight for that arm's own frame (the phone's seq of the
    # frame at the meta's stamp: the sent frame nearest to it, frames being 30 ms apart).
    for device, fs in ((LEFT, left_fs), (RIGHT, right_fs)):
        for f in fs:
            stamp = parsed[device][f.query].stamp_ns
            nearest = min(sent[device], key=lambda frame: abs(frame.stamp_ns - stamp))
            assert abs(nearest.stamp_ns - stamp) < 10_000_000
            assert f.frame_seq == nearest.seq
    # K = 2 plans: each arm's uncertainty, keyed by the same query.
    heard = {d: {json.loads(m.data)['query']: json.loads(m.data) for m in msgs}
             for d, msgs in unsure.items()}
    for f in left_fs:
        for device in (LEFT, RIGHT):
            assert heard[device][f.query]['samples'] == 2
            assert heard[device][f.query]['model_version'] == 'rig-v1'


def test_without_the_right_arm_connected_no_rig_query_is_made_and_the_reason_is_kept(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    ckpt = _bimanual_checkpoint(tmp_path / 'rig.ckpt', 'rig-v1')
    port = free_port()
    with inference_node(ros_context, executor, ckpt, model_process=False) as node, \
            running_bridge(ros_context, executor, port):
        wait_until(lambda: node.server.version == 'rig-v1', 30.0, 'model loaded')

        def reason() -> str:
            with node.lock:
                return node.unserved.get(LEFT, ('', 0.0))[0]

        async def go() -> list[Foresight]:
            left = await _connect(port, LEFT, 'left')
            try:
                for i in range(400):
                    await _frames([left], 1, start=i)
                    if reason():
                        break
                await _frames([left], 5, start=400)
                return _drain(left.foresight)
            finally:
                await left.close()

        got = asyncio.run(go())
    assert got == []
    assert node.server.batches == 0
    assert reason() == f'rig {RIG}: no phone is connected as its right arm'


def test_a_single_arm_model_serves_the_phones_of_a_rig_one_by_one(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    ckpt = _single_checkpoint(tmp_path / 'one.ckpt', 'one-v1')
    port = free_port()
    col = Collector(ros_context, executor)
    metas = {d: col.watch(topics.device_topic(d, topics.FORESIGHT_META), String)
             for d in (LEFT, RIGHT)}
    with inference_node(ros_context, executor, ckpt, model_process=False, samples=1) as node, \
            running_bridge(ros_context, executor, port):
        wait_until(lambda: node.server.version == 'one-v1', 30.0, 'model loaded')

        async def go() -> None:
            left, right = await _connect(port, LEFT, 'left'), await _connect(port, RIGHT, 'right')
            try:
                for i in range(400):
                    await _frames([left, right], 1, start=i)
                    if all(len(m) >= 2 for m in metas.values()) and len(node.members) == 2:
                        break
            finally:
                await left.close()
                await right.close()

        asyncio.run(go())
    assert node.members == {LEFT: (RIG, 'left'), RIGHT: (RIG, 'right')}   # from the bridge
    for device, msgs in metas.items():
        raw = [json.loads(m.data) for m in msgs]
        assert [m['query'] for m in raw] == list(range(len(raw)))   # its own queries
        assert {m['extra']['device'] for m in raw} == {device}
        assert all('rig' not in m and 'partner' not in m for m in raw)   # JSON as before


# -- bag parity: a rig take replayed gives the live path the reader's paired observations -------

def _record_rig_take(context: Context, executor: SingleThreadedExecutor, data: Path,
                     frames: int, right_world_in_left: np.ndarray | None = None) -> Path:
    """One rig take of both phones through the real bridge and writer, with
    ``right_world_in_left`` latched as the rig aligner does before the take (None: no
    aligner runs); its bag."""
    port = free_port()
    writer = writer_node(context, data)
    executor.add_node(writer)
    aligner = None
    try:
        with running_bridge(context, executor, port) as bridge:
            if right_world_in_left is not None:
                aligner = AlignmentPublisher(context, RIG, LEFT, RIGHT)
                aligner.publish(right_world_in_left, 1)
                wait_until(aligner.heard, 20.0, 'writer subscribed to the rig alignment')
            asyncio.run(_take(bridge, writer, port, frames))
    finally:
        if aligner is not None:            # gone before the replay: only the bag aligns it
            aligner.node.destroy_node()
        executor.remove_node(writer)
        writer.destroy_node()
    (name,) = bag_dirs(data)
    return data / 'episodes' / name


async def _take(bridge: PhoneBridgeNode, writer: Any, port: int, frames: int) -> None:
    def published(device: str) -> int:
        stats = bridge.server.stats().get(device)
        return 0 if stats is None else stats.frames

    left, right = await _connect(port, LEFT, 'left'), await _connect(port, RIGHT, 'right')
    phones = [left, right]

    async def send(count: int, start: int) -> None:
        """Frames from both phones, once the bridge has published them all."""
        before = {d: published(d) for d in (LEFT, RIGHT)}
        await _frames(phones, count, start)
        await asyncio.to_thread(wait_until, lambda: all(
            published(d) == before[d] + count for d in (LEFT, RIGHT)), 10.0,
            'the bridge published every frame')
    try:
        for p in phones:
            await p.send_robot_base(BASES[p.hello.device])
        for i in range(400):
            await send(1, i)
            if all(writer.ready_for(d, STREAMS) for d in (LEFT, RIGHT)):
                break
        await send(3, 500)                        # frames the writer heard, just before
        episode = await left.start_episode(retry_until_recording=True)
        for p in phones:
            assert (await asyncio.wait_for(p.episode_ack.get(), 10)).status == 'recording'
        await send(frames, 1000)
        await left.stop_episode(episode)
        for p in phones:
            ack = await asyncio.wait_for(p.episode_ack.get(), 10)
            assert (ack.action, ack.status) == ('stop', 'saved'), ack
    finally:
        for p in phones:
            await p.close()


def _live_rig_observations(context: Context, executor: SingleThreadedExecutor, bag: Path,
                           ckpt: Path) -> tuple[dict[int, tuple[int, Observation]],
                                                np.ndarray | None]:
    """Replay ``bag`` (stamps as recorded) into an inference node: by left frame stamp, the
    right frame stamp and the observation of each rig query; and the rig's world alignment
    the node heard (None: none)."""
    heard: dict[int, tuple[int, Observation]] = {}
    lock = threading.Lock()

    def listen(result: QueryResult) -> None:
        assert result.observation is not None, result.error
        rig = result.request.rig
        assert rig is not None
        with lock:
            heard[rig.left.frame.stamp_ns] = (rig.right.frame.stamp_ns, result.observation)

    replay = None
    with inference_node(context, executor, ckpt, devices=[LEFT, RIGHT],
                        model_process=False) as node, spinning(executor):
        node.server.add_listener(listen)
        try:
            wait_until(lambda: node.server.version == 'rig-parity', 30.0, 'model loaded')
            replay = BagReplayNode(context=context, parameter_overrides=[
                Parameter('path', value=str(bag)), Parameter('remap_stamps', value=False),
                Parameter('rate', value=0.5), Parameter('delay_s', value=1.5),
                Parameter('exit_when_done', value=False)])
            wait_until(lambda: len(node.members) == 2, 10.0, 'the replayed sessions')
            wait_until(replay.done.is_set, 60.0, 'replay done')
            session = node.devices[LEFT].session
            wait_until(lambda: session.in_flight is None, 10.0, 'last query answered')
        finally:
            if replay is not None:
                replay.destroy_node()
    assert node.members == {LEFT: (RIG, 'left'), RIGHT: (RIG, 'right')}
    with lock:
        return dict(heard), node.rigs[RIG].world(LEFT, RIGHT)


@pytest.mark.parametrize('aligned', [False, True], ids=['shared_world', 'aligned'])
def test_a_replayed_rig_take_gives_the_live_path_the_readers_paired_observations(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path,
        aligned: bool) -> None:
    """Replayed, a take with the rig's world alignment is served in the left arm's world by
    the alignment from the bag, as the reader maps it; one without in one shared world."""
    bag = _record_rig_take(ros_context, executor, tmp_path / 'data', frames=20,
                           right_world_in_left=RIGHT_IN_LEFT if aligned else None)
    ckpt = _bimanual_checkpoint(tmp_path / 'parity.ckpt', 'rig-parity', exec_horizon=1,
                                action_dt=0.001)          # a query at every left frame
    with EpisodeReader(bag) as reader:
        assert reader.meta.devices == (LEFT, RIGHT)
        assert reader.meta.alignment == ('recorded' if aligned else 'none')
        alignments = rig_alignments(reader)
        raw_rights = reader.frames(RIGHT)
        lefts, rights = paired_rig_frames(reader.frames(LEFT), raw_rights,
                                          alignments=alignments)
        bases = {'left': reader.robot_base(LEFT), 'right': reader.robot_base(RIGHT)}
    assert len(lefts) == 20 and all(f.valid for f in lefts)
    assert (alignments is not None) == aligned
    worlds = (np.tile(np.eye(4), (len(rights), 1, 1)) if alignments is None
              else alignments.at([f.stamp_ns for f in rights]))
    if aligned:
        np.testing.assert_allclose(worlds, np.tile(RIGHT_IN_LEFT, (len(rights), 1, 1)),
                                   atol=1e-9)
    right_base = bases['right']
    assert right_base is not None
    offline = {lf.stamp_ns: (rf.stamp_ns, build_observation(
        SPEC, {'left': lf, 'right': rf}, {'left': bases['left'], 'right': world @ right_base}))
        for lf, rf, world in zip(lefts, rights, worlds, strict=True)}
    if aligned:      # the alignment matters: the same frames in one shared world differ
        shared_lefts, shared_rights = paired_rig_frames(lefts, raw_rights)
        shared = build_observation(SPEC, {'left': shared_lefts[0], 'right': shared_rights[0]},
                                   bases)
        assert not np.allclose(offline[lefts[0].stamp_ns][1].low_dim[18:27],
                               shared.low_dim[18:27])

    live, heard_world = _live_rig_observations(ros_context, executor, bag, ckpt)

    if aligned:
        assert heard_world is not None
        np.testing.assert_allclose(heard_world, RIGHT_IN_LEFT, atol=1e-9)
    else:
        assert heard_world is None

    assert set(live) <= set(offline)          # the live path saw only recorded left frames
    compared = sorted(live)
    assert len(compared) >= 3, f'only {len(compared)} of {len(lefts)} left frames were queried'
    for stamp in compared:
        (got_right, got), (want_right, want) = live[stamp], offline[stamp]
        assert got_right == want_right, stamp     # the same right frame paired
        assert got.image is not None and want.image is not None
        assert got.image.shape == want.image.shape == (32, 64, 3)
        assert got.image.tobytes() == want.image.tobytes(), stamp
        assert got.low_dim.dtype == want.low_dim.dtype == np.float32
        assert got.low_dim.shape == (29,)
        np.testing.assert_array_equal(got.low_dim, want.low_dim, err_msg=str(stamp))
    # Neighbouring frames differ (the poses move), so a frame off by one would show.
    stamps = sorted(offline)
    assert not np.array_equal(offline[stamps[0]][1].low_dim, offline[stamps[1]][1].low_dim)
