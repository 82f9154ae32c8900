"""Bridge + dataset writer + reference client over a real WebSocket and real DDS."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from bridge_rig import JPEG, phone, running_bridge
from conftest import free_port, wait_until
from dataset_helpers import assert_index_rebuilds_identically, bag_dirs
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rosbags.rosbag2 import Reader
from writer_rig import writer_node

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.phone import PhoneClientError
from robopocket_ros.protocol import errors as codes
from robopocket_ros.wire import topics

DEV = 'pocket_left'
STREAMS = (topics.IMAGE, topics.CAMERA_INFO, topics.TCP_POSE, topics.GRIPPER, topics.TRACKING,
           topics.EPISODE, 'extras/force')


def test_three_takes_one_discarded_give_two_bags_that_read_back(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    port = free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    takes = [('demo', 'sort', 'stop', 12), ('demo', 'sort', 'discard', 7),
             ('correction', 'pour', 'stop', 9)]
    try:
        with running_bridge(ros_context, executor, port):
            async def go() -> tuple[list[str], list[object], list[object]]:
                p = phone(port, device=DEV, user='ana', rig='bench')
                await p.connect()
                # a first frame creates the bridge's extras publisher for the writer to find
                await p.send_frame((0, 0, 0, 0, 0, 0, 1), image=JPEG, extras={'force': [0.0]})
                await asyncio.to_thread(wait_until, lambda: writer.ready_for(DEV, STREAMS),
                                        20.0, 'writer subscribed to the phone topics')
                episodes, acks, replays = [], [], []
                for kind, task, end, frames in takes:
                    episode = await p.start_episode(kind=kind, task=task)
                    acks.append(await asyncio.wait_for(p.episode_ack.get(), 10))
                    for i in range(frames):
                        await p.send_frame((0.01 * i, 0, 0, 0, 0, 0, 1), gripper_width=0.002 * i,
                                           image=JPEG, extras={'force': [float(i)]})
                        await asyncio.sleep(0.01)
                    if end == 'stop':
                        await p.stop_episode(episode, kind=kind)
                    else:
                        await p.discard_episode(episode, kind=kind)
                    acks.append(await asyncio.wait_for(p.episode_ack.get(), 10))
                    if end == 'stop':
                        replays.append(await asyncio.wait_for(p.replay.get(), 10))
                    episodes.append(episode)
                await p.close()
                return episodes, acks, replays

            episodes, acks, replays = asyncio.run(go())
    finally:
        writer.destroy_node()
    assert [(a.episode, a.action, a.status, a.frames) for a in acks] == [
        (episodes[0], 'start', 'recording', 0), (episodes[0], 'stop', 'saved', 12),
        (episodes[1], 'start', 'recording', 0), (episodes[1], 'discard', 'discarded', 7),
        (episodes[2], 'start', 'recording', 0), (episodes[2], 'stop', 'saved', 9)]
    assert [len(r.poses) for r in replays] == [len(r.gripper) for r in replays]
    dirs = bag_dirs(data)
    assert len(dirs) == 2
    for name, (kind, task, _, frames), episode in zip(dirs, (takes[0], takes[2]),
                                                      (episodes[0], episodes[2]), strict=True):
        bag = data / 'episodes' / name
        with Reader(bag) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {f'/{DEV}/camera/image/compressed': frames, f'/{DEV}/tcp_pose': frames,
                          f'/{DEV}/gripper': frames, f'/{DEV}/tracking': frames,
                          f'/{DEV}/extras/force': frames, f'/{DEV}/camera/camera_info': 1,
                          f'/{DEV}/camera/tcp_to_camera': 1, f'/{DEV}/episode': 2,
                          '/tf': frames, '/tf_static': 1}
        with (bag / f'{name}.mcap').open('rb') as handle:
            mcap = make_reader(handle, decoder_factories=[DecoderFactory()])
            grips = [m.position[0] for _, _, _, m in
                     mcap.iter_decoded_messages(topics=[f'/{DEV}/gripper'])]
        assert grips == [0.002 * i for i in range(frames)]
        with EpisodeReader(bag) as reader:
            meta = reader.meta
            frame_list = reader.frames()
        assert (meta.client_episode, meta.device, meta.kind, meta.task, meta.user, meta.rig,
                meta.status, meta.frames, meta.invalid_frames) == (
            episode, DEV, kind, task, 'ana', 'bench', 'complete', frames, 0)
        assert meta.start_ns < frame_list[0].stamp_ns <= frame_list[-1].stamp_ns < meta.stop_ns
        assert [f.extras['force'].tolist() for f in frame_list] == [[float(i)]
                                                                   for i in range(frames)]
        assert all(f.jpeg == JPEG for f in frame_list)
    assert_index_rebuilds_identically(data)


def test_phone_vanishing_mid_episode_keeps_it_marked_incomplete(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    port = free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    try:
        with running_bridge(ros_context, executor, port):
            async def go() -> str:
                p = phone(port, device=DEV)
                await p.connect()
                await asyncio.to_thread(wait_until, lambda: writer.ready_for(
                    DEV, (topics.EPISODE, topics.TCP_POSE, topics.GRIPPER)), 20.0,
                    'writer subscribed')
                episode = await p.start_episode(task='sort')
                await asyncio.wait_for(p.episode_ack.get(), 10)
                for i in range(5):
                    await p.send_frame((0.01 * i, 0, 0, 0, 0, 0, 1), gripper_width=0.01)
                    await asyncio.sleep(0.01)
                p.abort()  # the TCP connection drops: no stop, no close handshake
                return episode

            episode = asyncio.run(go())
            wait_until(lambda: DataRoot(data).load_index() != [], 15, 'the episode saved')
    finally:
        writer.destroy_node()
    (meta,) = DataRoot(data).load_index()
    assert (meta.client_episode, meta.status, meta.frames, meta.reason) == (
        episode, 'incomplete', 5, 'disconnected')


def test_a_device_the_writer_has_no_room_for_is_refused_at_its_hello(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    """With room for one device's topics (max_topics 16, a device needs 15), the first
    phone is recorded; the bridge hears from /dataset/status that there is no room left and
    refuses a new name's hello (4012) instead of letting it stream unrecorded."""
    port = free_port()
    writer = writer_node(ros_context, tmp_path / 'data', max_topics=16, status_period_s=0.5)
    executor.add_node(writer)
    try:
        with running_bridge(ros_context, executor, port) as bridge:
            async def go() -> tuple[int | None, str]:
                async with phone(port, device=DEV) as first:
                    await first.send_frame((0, 0, 0, 0, 0, 0, 1), image=JPEG)
                    await asyncio.to_thread(wait_until, lambda: writer.ready_for(
                        DEV, (topics.TCP_POSE, topics.GRIPPER)), 30.0, 'the first recorded')
                    await asyncio.to_thread(
                        wait_until, lambda: bridge.server._book.recording_room == 0, 30.0,
                        'the writer reporting no room')
                    with pytest.raises(PhoneClientError) as err:
                        await phone(port, device='pocket_right').connect()
                    return err.value.code, str(err.value)
            code, reason = asyncio.run(go())
        assert code == codes.CLOSE_TOO_MANY_DEVICES and 'dataset writer' in reason
    finally:
        executor.remove_node(writer)
        writer.destroy_node()
