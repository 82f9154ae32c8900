"""Rig takes: two phones (left and right arm of one rig) through the real bridge and writer."""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import Awaitable, Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from bridge_rig import JPEG, TCP_IN_CAMERA, phone, running_bridge
from conftest import free_port, wait_until
from dataset_helpers import bag_dirs, frame_messages, pose_at
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from std_msgs.msg import String
from writer_rig import AlignmentPublisher, writer_node

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.dataset.cdr import deserialize
from robopocket_ros.dataset.reading.pairing import (
    paired_rig_frames,
    rig_alignments,
    rig_frame_pairs,
)
from robopocket_ros.dataset.reading.reader import HOLD_SLACK_NS, hold_indices
from robopocket_ros.dataset.reading.samples import SampleDataset, episode_samples
from robopocket_ros.dataset.recording.recorder import Incoming, Recorder, Saved
from robopocket_ros.domain.events import EpisodeAction, EpisodeEvent
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.geometry import (
    invert,
    matrix_from_pose7,
    matrix_to_pose7,
    pose9_from_matrix,
    relative,
    tcp_from_arkit_camera,
    world_to_arkit,
)
from robopocket_ros.msg_adapters.transform import transform_stamped_to_msg
from robopocket_ros.nodes.phone_bridge import PhoneBridgeNode
from robopocket_ros.phone import PhoneClient
from robopocket_ros.protocol import EpisodeAck, Pose7
from robopocket_ros.rig import WorldAlignment
from robopocket_ros.wire import topics
from robopocket_ros.wire.topics import device_world_frame, split_device_topic

LEFT, RIGHT = 'pocket_left', 'pocket_right'
RIG = 'bench'
SYNC_BOUND_MS = 5.0
"""The clock-sync bound both arms' frames must pair within (the paper's)."""
STREAMS = (topics.EPISODE, topics.TCP_POSE, topics.GRIPPER, topics.IMAGE)
POSE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


class Rig:
    """The bridge and the writer running, and the two arms' phones."""

    def __init__(self, bridge: PhoneBridgeNode, writer: Any, port: int, data: Path) -> None:
        self.bridge, self.writer, self.port, self.data = bridge, writer, port, data
        self.phones: dict[str, PhoneClient] = {}

    async def connect(self, device: str, **kwargs: Any) -> PhoneClient:
        arm = 'left' if device == LEFT else 'right'
        p = self.phones[device] = phone(self.port, device=device, rig=RIG, arm=arm, **kwargs)
        await p.connect()
        await asyncio.to_thread(wait_until, lambda: self.writer.ready_for(
            device, (topics.EPISODE,)), 20.0, f'writer subscribed to {device}')
        return p

    def published(self, device: str) -> int:
        """Frames the bridge has published for the device's live session."""
        stats = self.bridge.server.stats().get(device)
        return 0 if stats is None else stats.frames

    async def frames(self, count: int, devices: tuple[str, ...] = (LEFT, RIGHT)) -> None:
        """``count`` frames from each phone, captured at the same instants (each stamped by
        its own clock), once all have been published by the bridge."""
        before = {d: self.published(d) for d in devices}
        for i in range(count):
            instant = time.time_ns()
            for device in devices:
                p = self.phones[device]
                await p.send_frame((0.01 * i, 0, 0, 0, 0, 0, 1), gripper_width=0.002 * i,
                                   image=JPEG, stamp_ns=instant + p.clock_offset_ns)
            await asyncio.sleep(0.02)
        await asyncio.to_thread(wait_until, lambda: all(
            self.published(d) == before[d] + count for d in devices), 10.0,
            'the bridge published every frame')

    async def streaming(self) -> None:
        """Both phones streaming, with the writer subscribed to their frame topics."""
        await self.frames(1)
        await asyncio.to_thread(wait_until, lambda: all(
            self.writer.ready_for(d, STREAMS) for d in self.phones), 20.0,
            'writer subscribed to both phones')
        await self.frames(2)


@contextmanager
def rig_system(ros_context: Context, executor: SingleThreadedExecutor,
               tmp_path: Path) -> Iterator[Rig]:
    data = tmp_path / 'data'
    port = free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    try:
        with running_bridge(ros_context, executor, port) as bridge:
            yield Rig(bridge, writer, port, data)
    finally:
        writer.destroy_node()


def run(rig: Rig, go: Callable[[], Awaitable[None]]) -> None:
    async def main() -> None:
        try:
            await go()
        finally:
            for p in rig.phones.values():
                await p.close()
    asyncio.run(main())


async def ack(p: PhoneClient, action: str) -> EpisodeAck:
    """The phone's next ack, which must answer ``action``."""
    got = await asyncio.wait_for(p.episode_ack.get(), 10)
    assert got.action == action, got
    return got


def summary(a: EpisodeAck) -> tuple[str, str, str | None]:
    return a.action, a.status, a.device


def test_start_left_stop_right_records_one_episode_of_both_arms(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    frames = 15
    acks: dict[str, list[EpisodeAck]] = {LEFT: [], RIGHT: []}
    with rig_system(ros_context, executor, tmp_path) as rig:
        async def go() -> None:
            left, right = await rig.connect(LEFT), await rig.connect(RIGHT)
            await rig.streaming()
            episode = await left.start_episode(task='fold', retry_until_recording=True)
            for p in (left, right):
                acks[p.hello.device].append(await ack(p, 'start'))
            assert right.recording == episode            # the right phone learns the take
            await rig.frames(frames)
            await right.stop_episode(episode, outcome='success')
            for p in (left, right):
                acks[p.hello.device].append(await ack(p, 'stop'))
                replay = await asyncio.wait_for(p.replay.get(), 10)
                assert replay.episode == episode and replay.poses
            assert left.recording is None and right.recording is None
        run(rig, go)
    for device in (LEFT, RIGHT):
        assert [summary(a) for a in acks[device]] == [
            ('start', 'recording', LEFT), ('stop', 'saved', RIGHT)]
        assert acks[device][1].frames == 2 * frames and acks[device][1].reason == ''
    (name,) = bag_dirs(rig.data)
    (meta,) = DataRoot(rig.data).load_index()
    assert (meta.episode_id, meta.rig, meta.devices, meta.device, meta.arm, meta.status,
            meta.frames, meta.outcome, meta.task) == (
        name, RIG, (LEFT, RIGHT), LEFT, 'left', 'complete', 2 * frames, 'success', 'fold')
    with Reader(rig.data / 'episodes' / name) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    for device in (LEFT, RIGHT):
        assert counts[f'/{device}/tcp_pose'] == frames
        assert counts[f'/{device}/camera/image/compressed'] == frames
        assert counts[f'/{device}/camera/camera_info'] == 1
    assert (counts[f'/{LEFT}/episode'], counts[f'/{RIGHT}/episode']) == (1, 1)
    with EpisodeReader(rig.data / 'episodes' / name) as reader:
        for device in (LEFT, RIGHT):
            got = reader.frames(device, images=False)
            assert [round(float(f.gripper_width), 6) for f in got] == [
                round(0.002 * i, 6) for i in range(frames)]
        assert rig_alignments(reader) is None       # no aligner ran: one shared world
    assert meta.alignment == 'none'
    # Both phones at the same poses: the right TCP in the left TCP's frame stays identity.
    ds = SampleDataset([rig.data / 'episodes' / name], BIMANUAL, pred_horizon=2)
    assert len(ds)
    np.testing.assert_allclose(ds.low_dim[:, 18:27], np.tile(pose9_from_matrix(np.eye(4)),
                                                              (len(ds), 1)), atol=1e-12)


@pytest.mark.parametrize('starter', [LEFT, RIGHT])
def test_a_discard_from_either_phone_discards_the_rig_take(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path,
        starter: str) -> None:
    discarder = RIGHT if starter == LEFT else LEFT
    acks: dict[str, list[EpisodeAck]] = {LEFT: [], RIGHT: []}
    with rig_system(ros_context, executor, tmp_path) as rig:
        async def go() -> None:
            await rig.connect(LEFT)
            await rig.connect(RIGHT)
            await rig.streaming()
            episode = await rig.phones[starter].start_episode(retry_until_recording=True)
            for device, p in rig.phones.items():
                acks[device].append(await ack(p, 'start'))
            await rig.frames(5)
            await rig.phones[discarder].discard_episode(episode)
            for device, p in rig.phones.items():
                acks[device].append(await ack(p, 'discard'))
        run(rig, go)
    for device in (LEFT, RIGHT):
        assert [summary(a) for a in acks[device]] == [
            ('start', 'recording', starter), ('discard', 'discarded', discarder)]
        assert acks[device][1].frames == 10
    assert bag_dirs(rig.data) == [] and DataRoot(rig.data).load_index() == []
    assert list((rig.data / '.incoming').iterdir()) == []


def test_a_start_without_the_partner_connected_or_streaming_is_rejected(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    acks: dict[str, list[EpisodeAck]] = {LEFT: [], RIGHT: []}
    with rig_system(ros_context, executor, tmp_path) as rig:
        async def go() -> None:
            left = await rig.connect(LEFT)
            await rig.frames(1, (LEFT,))
            await asyncio.to_thread(wait_until, lambda: rig.writer.ready_for(LEFT, STREAMS),
                                    20.0, 'writer subscribed to the left phone')
            await left.start_episode()                 # alone: no right arm connected
            acks[LEFT].append(await ack(left, 'start'))
            right = await rig.connect(RIGHT)           # connected, but sends no frame
            await left.start_episode()
            for p in (left, right):
                acks[p.hello.device].append(await ack(p, 'start'))
        run(rig, go)
    alone, silent = acks[LEFT]
    assert summary(alone) == ('start', 'rejected', LEFT)
    assert alone.reason == (f'rig {RIG}: no phone is connected as its right arm; connect both '
                            'phones before a take')
    assert summary(silent) == ('start', 'rejected', LEFT)
    assert silent.reason.startswith(f'rig {RIG}: {RIGHT} (right arm) sent no frame in the 1 s '
                                    'before the start')
    assert acks[RIGHT] == [silent]
    assert bag_dirs(rig.data) == []


def test_the_right_phone_dropping_mid_take_saves_it_incomplete_naming_it(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    frames = 8
    acks: list[EpisodeAck] = []
    with rig_system(ros_context, executor, tmp_path) as rig:
        async def go() -> None:
            left, right = await rig.connect(LEFT), await rig.connect(RIGHT)
            await rig.streaming()
            await left.start_episode(retry_until_recording=True)
            acks.append(await ack(left, 'start'))
            await rig.frames(frames)
            right.abort()                  # the TCP connection drops: no stop, no close
            acks.append(await ack(left, 'abort'))
            del rig.phones[RIGHT]
        run(rig, go)
    assert [summary(a) for a in acks] == [('start', 'recording', LEFT),
                                         ('abort', 'saved', RIGHT)]
    assert acks[1].reason == f'{RIGHT} (right arm): disconnected'
    (meta,) = DataRoot(rig.data).load_index()
    assert (meta.status, meta.reason, meta.devices, meta.frames) == (
        'incomplete', f'{RIGHT} (right arm): disconnected', (LEFT, RIGHT), 2 * frames)


def test_both_arms_frames_pair_within_the_clock_sync_bound(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    frames = 30
    with rig_system(ros_context, executor, tmp_path) as rig:
        async def go() -> None:
            jitter = random.Random(5)

            def link() -> float:
                return 0.010 + jitter.uniform(-0.010, 0.010)
            left = await rig.connect(LEFT, clock_offset_ns=3_700_000_000, link_delay=link)
            right = await rig.connect(RIGHT, clock_offset_ns=-1_250_000_000, link_delay=link)
            await rig.streaming()
            await asyncio.sleep(2.0)                   # the sync burst
            await rig.frames(1)
            episode = await right.start_episode(retry_until_recording=True)
            for p in (left, right):
                await ack(p, 'start')
            await rig.frames(frames)
            await left.stop_episode(episode)
            for p in (left, right):
                assert (await ack(p, 'stop')).status == 'saved'
        run(rig, go)
    (record,) = DataRoot(rig.data).episodes()
    with EpisodeReader(record) as reader:
        pairs = rig_frame_pairs(reader)
    assert len(pairs.left_ns) == frames and record.meta.status == 'complete'
    assert max(pairs.percentiles_ms(100)) < SYNC_BOUND_MS


# ---- the rig's world alignment in the take ---------------------------------------------------

BIMANUAL = ObservationSpec(image_size=None, arms=('left', 'right'))
F64 = npt.NDArray[np.float64]


def turn(x: float, y: float, z: float, yaw_deg: float, pitch_deg: float = 0.0) -> F64:
    """A 4×4 pose at (x, y, z) turned ``yaw`` about z, then ``pitch`` about y."""
    yaw, pitch = np.radians(yaw_deg) / 2, np.radians(pitch_deg) / 2
    q_yaw = np.array([0.0, 0.0, np.sin(yaw), np.cos(yaw)])
    pose = matrix_from_pose7([x, y, z, *q_yaw])
    pose[:3, :3] = pose[:3, :3] @ matrix_from_pose7(
        [0, 0, 0, 0.0, np.sin(pitch), 0.0, np.cos(pitch)])[:3, :3]
    return pose


def test_a_rig_take_records_the_world_alignment_and_reads_the_right_arm_in_the_left_world(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    """The right phone's world is T⁻¹ · the left's (T changes mid-take, as a new sighting
    republishes it): read back with the recorded T, the two arms are where they were in
    one world."""
    first, then = turn(0.8, -1.5, 0.05, 70.0), turn(0.82, -1.49, 0.04, 71.0, 2.0)
    tcp_in_camera = matrix_from_pose7(TCP_IN_CAMERA)
    right_in_left_tcp = turn(0.05, -0.45, 0.02, -20.0, 10.0)   # in the one world
    camera = turn(0.3, 0.2, 1.2, 0.0)                             # left camera, ARKit world
    frames = 6
    stamps: list[int] = []
    sent: dict[str, list[F64]] = {LEFT: [], RIGHT: []}    # shared-world TCPs, per frame
    publisher = AlignmentPublisher(ros_context, RIG, LEFT, RIGHT)

    def camera_poses(i: int, right_world_in_left: F64) -> dict[str, Pose7]:
        left = camera @ matrix_from_pose7([0.01 * i, 0.0, -0.005 * i, 0.0, 0.0, 0.0, 1.0])
        left_tcp = tcp_from_arkit_camera(left, tcp_in_camera)
        right_tcp = left_tcp @ right_in_left_tcp
        sent[LEFT].append(left_tcp)
        sent[RIGHT].append(right_tcp)
        # The right phone's camera in its own world: T⁻¹ · the shared world.
        right = world_to_arkit(invert(right_world_in_left) @ right_tcp) @ invert(tcp_in_camera)
        return {LEFT: tuple(matrix_to_pose7(left)), RIGHT: tuple(matrix_to_pose7(right))}

    with rig_system(ros_context, executor, tmp_path) as rig:
        publisher.publish(first, 111)          # before the take, before the phones connect
        wait_until(publisher.heard, 20.0, 'writer subscribed to the rig alignment')

        async def batch(right_world_in_left: F64) -> None:
            before = {d: rig.published(d) for d in (LEFT, RIGHT)}
            for _ in range(frames):
                poses = camera_poses(len(stamps), right_world_in_left)
                instant = time.time_ns()
                stamps.append(instant)
                for device, p in rig.phones.items():
                    await p.send_frame(poses[device], gripper_width=0.01, stamp_ns=instant)
                await asyncio.sleep(0.02)
            await asyncio.to_thread(wait_until, lambda: all(
                rig.published(d) == before[d] + frames for d in (LEFT, RIGHT)), 10.0,
                'the bridge published every frame')

        async def go() -> None:
            left, right = await rig.connect(LEFT), await rig.connect(RIGHT)
            await left.send_robot_base((0.5, 0.0, -0.2, 0.0, 0.0, 0.0, 1.0))
            await right.send_robot_base((-0.3, 0.1, -0.4, 0.0, 0.38268343, 0.0, 0.92387953))
            await rig.streaming()
            await asyncio.to_thread(wait_until, lambda: all(
                rig.writer.ready_for(d, (topics.ROBOT_BASE,)) for d in (LEFT, RIGHT)), 20.0,
                'writer subscribed to the robot bases')
            episode = await left.start_episode(retry_until_recording=True)
            for p in (left, right):
                await ack(p, 'start')
            await batch(first)
            await asyncio.sleep(0.05)
            publisher.publish(then, 222)       # a new sighting mid-take
            await asyncio.sleep(0.05)
            await batch(then)
            await right.stop_episode(episode)
            for p in (left, right):
                assert (await ack(p, 'stop')).status == 'saved'
        try:
            run(rig, go)
        finally:
            publisher.node.destroy_node()
    (record,) = DataRoot(rig.data).episodes()
    assert (record.meta.status, record.meta.alignment) == ('complete', 'recorded')
    transform_topic = topics.rig_topic(RIG, topics.RIG_RIGHT_IN_LEFT)
    json_topic = topics.rig_topic(RIG, topics.RIG_ALIGNMENT)
    with EpisodeReader(record) as reader:
        assert reader.meta.alignment == 'recorded'
        recorded = list(reader.messages([transform_topic]))
        texts = [deserialize(m.data, m.msgtype).data for m in reader.messages([json_topic])]
        alignments = rig_alignments(reader)
        raw_l, raw_r = reader.frames(LEFT, images=False), reader.frames(RIGHT, images=False)
        bases = {'left': reader.robot_base(LEFT), 'right': reader.robot_base(RIGHT)}
    # Both alignments are in the bag with their stamps; the first at the start of the take.
    assert [deserialize(m.data, m.msgtype).header.stamp.nanosec for m in recorded] == [111, 222]
    assert [WorldAlignment.from_json(t).stamp_ns for t in texts] == [111, 222]
    assert record.meta.start_ns <= recorded[0].log_ns < recorded[1].log_ns
    assert len(raw_l) == len(raw_r) == len(stamps) == 2 * frames
    assert raw_r[frames - 1].stamp_ns < recorded[1].log_ns < raw_r[frames].stamp_ns
    assert alignments is not None
    np.testing.assert_allclose(alignments.transforms, [first, then], atol=1e-12)

    left_f, right_f = paired_rig_frames(raw_l, raw_r, alignments=alignments)
    in_force = [first] * frames + [then] * frames
    for aligned, raw, world, true_tcp in zip(right_f, raw_r, in_force, sent[RIGHT],
                                             strict=True):
        np.testing.assert_allclose(aligned.tcp_pose, world @ raw.tcp_pose, atol=1e-9)
        np.testing.assert_allclose(aligned.tcp_pose, true_tcp, atol=1e-9)
    for a, b in zip(left_f, right_f, strict=True):
        np.testing.assert_allclose(relative(a.tcp_pose, b.tcp_pose), right_in_left_tcp,
                                   atol=1e-9)

    # Training: the right TCP in the left TCP's frame as in the one world; the right TCP in
    # its own robot base and both arms' actions as recorded (its own world).
    ds = SampleDataset([record], BIMANUAL, pred_horizon=2)
    assert bases['right'] is not None and len(ds) >= 2
    held = hold_indices([f.stamp_ns for f in left_f], ds.stamp_ns.tolist(), HOLD_SLACK_NS)
    np.testing.assert_allclose(ds.low_dim[:, 18:27], np.tile(
        pose9_from_matrix(right_in_left_tcp), (len(ds), 1)), atol=1e-5)
    np.testing.assert_allclose(ds.low_dim[:, 9:18], [
        pose9_from_matrix(relative(bases['right'], raw_r[i].tcp_pose)) for i in held], atol=1e-5)
    paired = dict(zip(BIMANUAL.arms, paired_rig_frames(raw_l, raw_r), strict=True))
    shared = episode_samples(paired, BIMANUAL, bases, pred_horizon=2)
    np.testing.assert_array_equal(ds.action, shared.action)
    np.testing.assert_array_equal(ds.low_dim[:, :9], shared.low_dim[:, :9])
    assert not np.allclose(ds.low_dim[:, 18:27], shared.low_dim[:, 18:27], atol=1e-3)


def _alignment(right_world_in_left: F64, pub_ns: int,
               devices: tuple[str, str] = (LEFT, RIGHT)) -> Incoming:
    msg = transform_stamped_to_msg(right_world_in_left, pub_ns, *map(device_world_frame,
                                                                     devices))
    topic = topics.rig_topic(RIG, topics.RIG_RIGHT_IN_LEFT)
    return Incoming('', topics.RIG_RIGHT_IN_LEFT, topic, 'geometry_msgs/msg/TransformStamped',
                    serialize_message(msg), pub_ns)


def test_a_rig_take_records_its_own_rigs_alignment_published_before_its_stop(
        tmp_path: Path) -> None:
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    shifted = turn(0.1, 0.0, 0.0, 10.0)
    try:
        rec = Recorder(root, grace_ns=10 * MS)
        rec.rig_message(_alignment(turn(0.5, 0.0, 0.0, 0.0), T0 - 50 * MS), 0)   # replaced
        rec.rig_message(_alignment(np.eye(4), T0 - 40 * MS), 0)
        for msg in (*_frame(LEFT, 0, T0 - 5 * MS), *_frame(RIGHT, 0, T0 - 5 * MS)):
            rec.message(msg, 0)
        rec.event(*_event(LEFT, 'start', T0), 0)
        for i in range(1, 4):
            for device in (LEFT, RIGHT):
                for msg in _frame(device, i, T0 + i * MS):
                    rec.message(msg, 0)
        rec.rig_message(_alignment(shifted, T0 + 2 * MS), 0)
        rec.rig_message(_alignment(shifted, T0 + 3 * MS, (LEFT, 'pocket_other')), 0)
        rec.event(*_event(RIGHT, 'stop', T0 + 10 * MS, frames=3, partner_frames=3), 0)
        rec.rig_message(_alignment(np.eye(4), T0 + 11 * MS), 0)     # after the stop
        out = rec.poll(20 * MS)
    finally:
        root.release()
    (saved,) = [o for o in out if isinstance(o, Saved)]
    assert (saved.record.meta.status, saved.record.meta.alignment) == ('complete', 'recorded')
    with EpisodeReader(saved.record) as reader:
        alignments = rig_alignments(reader)
    assert alignments is not None
    assert alignments.stamps_ns.tolist() == [T0, T0 + 2 * MS]
    np.testing.assert_allclose(alignments.transforms, [np.eye(4), shifted], atol=1e-12)
    np.testing.assert_allclose(alignments.at([T0 - MS, T0, T0 + 2 * MS - 1, T0 + 2 * MS]),
                               [np.eye(4), np.eye(4), np.eye(4), shifted], atol=1e-12)


# ---- the recorder alone: what the bridge's counts say about a rig take -----------------------

MS = 1_000_000
T0 = 1_700_000_000_000_000_000


def _frame(device: str, i: int, pub_ns: int) -> list[Incoming]:
    out = []
    for topic, msgtype, data, _ in frame_messages(device, T0 + i * 33 * MS, pose_at(0.01 * i),
                                                  0.001 * i):
        parts = split_device_topic(topic)
        assert parts is not None
        out.append(Incoming(parts[0], parts[1], topic, msgtype, data, pub_ns))
    return out


def _event(device: str, action: EpisodeAction, pub_ns: int, **kw: Any
           ) -> tuple[EpisodeEvent, Incoming]:
    arm = 'left' if device == LEFT else 'right'
    ev = EpisodeEvent(action=action, episode='e1', device=device, stamp_ns=pub_ns, rig=RIG,
                      arm=arm, partner=RIGHT if device == LEFT else LEFT, **kw)
    data = serialize_message(String(data=ev.to_json()))
    return ev, Incoming(device, topics.EPISODE, f'/{device}/episode', 'std_msgs/msg/String',
                        data, pub_ns)


def test_a_rig_take_missing_frames_of_one_arm_is_saved_incomplete_naming_it(
        tmp_path: Path) -> None:
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    try:
        rec = Recorder(root, grace_ns=10 * MS)
        for msg in (*_frame(LEFT, 0, T0 - 5 * MS), *_frame(RIGHT, 0, T0 - 5 * MS)):
            rec.message(msg, 0)
        out = rec.event(*_event(LEFT, 'start', T0), 0)
        assert [(a.device, a.payload['status']) for a in out] == [
            (LEFT, 'recording'), (RIGHT, 'recording')]
        for i in range(1, 4):
            for device in (LEFT, RIGHT):
                for msg in _frame(device, i, T0 + i * MS):
                    rec.message(msg, 0)
        rec.event(*_event(RIGHT, 'stop', T0 + 10 * MS, frames=3, partner_frames=4), 0)
        out = rec.poll(20 * MS)
    finally:
        root.release()
    (saved,) = [o for o in out if isinstance(o, Saved)]
    assert sorted(saved.replays) == [LEFT, RIGHT]
    assert saved.record.meta.status == 'incomplete'
    assert saved.record.meta.reason == (f'3 of the 4 frames the bridge published for {LEFT} '
                                        'were recorded')
    assert saved.record.meta.devices == (LEFT, RIGHT)


def test_a_frame_published_after_the_stop_but_handed_over_before_it_is_not_one_of_the_take(
        tmp_path: Path) -> None:
    """The writer hears each device's topics on their own subscriptions and queues: the
    right arm's frame published just after the left phone's stop can reach the recorder
    first. It is recorded, but the take holds exactly the frames the bridge counted."""
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    try:
        rec = Recorder(root, grace_ns=10 * MS)
        for msg in (*_frame(LEFT, 0, T0 - 5 * MS), *_frame(RIGHT, 0, T0 - 5 * MS)):
            rec.message(msg, 0)                      # both arms streaming before the start
        rec.event(*_event(LEFT, 'start', T0), 0)
        for i in range(1, 4):
            for device in (LEFT, RIGHT):
                for msg in _frame(device, i, T0 + i * MS):
                    rec.message(msg, 0)
        for msg in (*_frame(RIGHT, 4, T0 + 11 * MS), *_frame(LEFT, 4, T0 + 11 * MS)):
            rec.message(msg, 0)                      # after the stop, handed over first
        rec.event(*_event(LEFT, 'stop', T0 + 10 * MS, frames=3, partner_frames=3), 0)
        out = rec.poll(30 * MS)
    finally:
        root.release()
    (saved,) = [o for o in out if isinstance(o, Saved)]
    assert (saved.record.meta.status, saved.record.meta.reason) == ('complete', '')
