"""dataset_writer over real DDS: discovery, episodes, acks, replay, announcements, crashes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from conftest import spinning, wait_until
from dataset_helpers import assert_index_rebuilds_identically, bag_dirs
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader
from std_msgs.msg import String
from writer_rig import FakeBridge, writer_node

from robopocket_ros.dataset import DataRoot, EpisodeReader
from robopocket_ros.msg_adapters.events import json_to_msg
from robopocket_ros.nodes.kit.qos import EVENTS
from robopocket_ros.wire import topics

DEV = 'pocket_left'
PERIOD = 33_333_333


def record(bridge: FakeBridge, episode: str, n: int, end: str = 'stop', x0: float = 0.0,
           invalid: tuple[int, ...] = ()) -> list[int]:
    """Start, ``n`` frames, then stop/discard; returns the frame stamps."""
    start = time.time_ns()
    bridge.event('start', episode, start, task='sort', kind='demo', user='ana')
    stamps = []
    for i in range(n):
        stamp = start + (i + 1) * PERIOD
        bridge.frame(stamp, x0 + 0.01 * i, 0.001 * i)
        stamps.append(stamp)
        time.sleep(0.002)
    if invalid:
        bridge.verdicts([(i, stamps[i], i not in invalid) for i in range(n)], stamps[-1])
    bridge.event(end, episode, time.time_ns(), task='sort')
    return stamps


def test_writer_records_stops_and_drops_discarded_takes(ros_context: Context,
                                                        executor: SingleThreadedExecutor,
                                                        tmp_path: Path) -> None:
    data = tmp_path / 'data'
    bridge = FakeBridge(ros_context)
    writer = writer_node(ros_context, data)
    try:
        with spinning(executor, bridge.node, writer):
            bridge.latched(time.time_ns())
            wait_until(bridge.writer_matched, 15, 'writer subscribed to every stream')
            record(bridge, 'ep-a', 20, invalid=(3, 4))
            wait_until(lambda: len(bridge.acks) == 2, 10, 'ep-a saved')
            record(bridge, 'ep-b', 10, end='discard')
            wait_until(lambda: len(bridge.acks) == 4, 10, 'ep-b discarded')
            record(bridge, 'ep-c', 15)
            wait_until(lambda: len(bridge.acks) == 6 and len(bridge.replays) == 2, 10,
                       'ep-c saved and replayed')
            wait_until(lambda: len(bridge.announced) == 2, 10, 'two announcements')
    finally:
        writer.destroy_node()
    assert [(a['episode'], a['action'], a['status']) for a in bridge.acks] == [
        ('ep-a', 'start', 'recording'), ('ep-a', 'stop', 'saved'),
        ('ep-b', 'start', 'recording'), ('ep-b', 'discard', 'discarded'),
        ('ep-c', 'start', 'recording'), ('ep-c', 'stop', 'saved')]
    assert [(a['frames'], a['invalid_frames']) for a in bridge.acks[1::2]] == [
        (20, 2), (10, 0), (15, 0)]
    dirs = bag_dirs(data)
    assert len(dirs) == 2
    assert [a['path'] for a in bridge.announced] == [str(data / 'episodes' / d) for d in dirs]
    assert [(a['client_episode'], a['device'], a['kind'], a['status'], a['frames'],
             a['invalid_frames'], a['task']) for a in bridge.announced] == [
        ('ep-a', DEV, 'demo', 'complete', 20, 2, 'sort'),
        ('ep-c', DEV, 'demo', 'complete', 15, 0, 'sort')]
    expected = {'camera/image/compressed': None, 'camera/camera_info': 1, 'tcp_pose': None,
                'gripper': None, 'tracking': None, 'episode': 2, 'robot_base': 1,
                'extras/force': None}
    derived = {'/tf': None, '/tf_static': 1}     # per tcp_pose; robot_base
    for name, frames in zip(dirs, (20, 15), strict=True):
        with Reader(data / 'episodes' / name) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
            qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        want = {f'/{DEV}/{k}': frames if v is None else v for k, v in expected.items()}
        want |= {k: frames if v is None else v for k, v in derived.items()}
        if frames == 20:
            want[f'/{DEV}/validity'] = 1
        assert counts == want
        (latched,) = qos[f'/{DEV}/camera/camera_info']
        assert (latched.reliability, latched.durability) == (QosReliability.RELIABLE,
                                                             QosDurability.TRANSIENT_LOCAL)
    with EpisodeReader(data / 'episodes' / dirs[0]) as reader:
        frames = reader.frames()
        assert (reader.meta.user, reader.meta.task, reader.meta.client_episode) == (
            'ana', 'sort', 'ep-a')
    assert [round(f.tcp_pose[0, 3], 6) for f in frames] == [round(0.01 * i, 6)
                                                             for i in range(20)]
    assert [f.valid for f in frames] == [i not in (3, 4) for i in range(20)]
    # extras are attached to their own frame by stamp: they carry (x, width) of it
    assert [f.extras['force'].tolist() for f in frames] == [
        [float(np.float32(0.01 * i)), float(np.float32(0.001 * i))] for i in range(20)]
    replay = bridge.replays[0]
    assert replay['episode'] == 'ep-a' and replay['dt'] == 0.1
    assert len(replay['poses']) == len(replay['gripper']) == len(replay['valid']) == 7
    assert replay['valid'][1] is False  # the tick at 100 ms holds frame 3
    assert_index_rebuilds_identically(data)
    assert os.listdir(data / '.incoming') == os.listdir(data / 'quarantine') == []


def test_stop_for_an_episode_that_is_not_recording_is_rejected(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    bridge = FakeBridge(ros_context)
    writer = writer_node(ros_context, tmp_path / 'data')
    try:
        with spinning(executor, bridge.node, writer):
            wait_until(bridge.writer_matched, 15, 'writer subscribed')
            bridge.event('stop', 'nope', time.time_ns())
            wait_until(lambda: len(bridge.acks) == 1, 10, 'an ack')
    finally:
        writer.destroy_node()
    assert bridge.acks[0]['status'] == 'rejected'
    assert bridge.acks[0]['reason'] == 'episode nope is not recording (recording: none)'
    assert bag_dirs(tmp_path / 'data') == []


def test_abort_keeps_the_episode_marked_incomplete(ros_context: Context,
                                                  executor: SingleThreadedExecutor,
                                                  tmp_path: Path) -> None:
    bridge = FakeBridge(ros_context)
    writer = writer_node(ros_context, tmp_path / 'data')
    try:
        with spinning(executor, bridge.node, writer):
            wait_until(bridge.writer_matched, 15, 'writer subscribed')
            record(bridge, 'ep-x', 6, end='abort')
            wait_until(lambda: len(bridge.announced) == 1, 10, 'the episode announced')
    finally:
        writer.destroy_node()
    meta = bridge.announced[0]
    assert (meta['status'], meta['frames'], meta['reason']) == (
        'incomplete', 6, 'the phone disconnected mid-episode')


def test_the_foresight_meta_and_uncertainty_of_a_take_are_recorded(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    bridge = FakeBridge(ros_context)
    foresight = {name: bridge.node.create_publisher(String, topics.device_topic(DEV, name),
                                                    EVENTS)
                 for name in (topics.FORESIGHT_META, topics.FORESIGHT_UNCERTAINTY)}
    writer = writer_node(ros_context, data)
    try:
        with spinning(executor, bridge.node, writer):
            wait_until(lambda: bridge.writer_matched() and all(
                pub.get_subscription_count() > 0 for pub in foresight.values()), 15,
                'writer subscribed to the foresight topics too')
            start = time.time_ns()
            bridge.event('start', 'ep-f', start, task='sort')
            wait_until(lambda: len(bridge.acks) == 1, 10, 'ep-f recording')  # then nothing
            for i in range(6):                                # of the take can come early
                stamp = start + (i + 1) * PERIOD
                bridge.frame(stamp, 0.01 * i, 0.04)
                for pub in foresight.values():
                    pub.publish(json_to_msg({'query': i, 'stamp_ns': stamp}))
                time.sleep(0.002)
            bridge.event('stop', 'ep-f', time.time_ns(), task='sort')
            wait_until(lambda: len(bridge.acks) == 2, 10, 'ep-f saved')
    finally:
        writer.destroy_node()
    (name,) = bag_dirs(data)
    with Reader(data / 'episodes' / name) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts[f'/{DEV}/foresight/meta'] == counts[f'/{DEV}/foresight/uncertainty'] == 6


def _start_writer(data: Path, env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, '-m', 'robopocket_ros.nodes.dataset_writer', '--ros-args',
         '-p', f'data_root:={data}', '-p', 'discovery_period_s:=0.1',
         '-p', 'flush_period_s:=0.1'],
        env=env, stdout=log.open('wb'), stderr=subprocess.STDOUT,
        cwd=Path(__file__).resolve().parent.parent)


def test_sigkill_mid_episode_keeps_earlier_episodes_and_recovers_the_cut_one(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path,
        ros_env: dict[str, str]) -> None:
    data = tmp_path / 'data'
    bridge = FakeBridge(ros_context)
    proc = _start_writer(data, ros_env, tmp_path / 'writer1.log')
    try:
        with spinning(executor, bridge.node):
            wait_until(bridge.writer_matched, 30, 'writer process subscribed')
            record(bridge, 'whole', 12)
            wait_until(lambda: len(bridge.announced) == 1, 15, 'first episode saved')
            bridge.event('start', 'cut', time.time_ns(), task='sort')
            start = time.time_ns()
            for i in range(30):
                bridge.frame(start + i * PERIOD, 0.01 * i, 0.0)
                time.sleep(0.003)
            incoming = data / '.incoming'
            wait_until(lambda: any(p.is_dir() and any(p.iterdir()) and
                                   next(p.iterdir()).stat().st_size > 30 * 1000
                                   for p in incoming.iterdir()), 15, 'cut episode on disk')
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        assert proc.returncode == -signal.SIGKILL
        assert len(bag_dirs(data)) == 1
        proc = _start_writer(data, ros_env, tmp_path / 'writer2.log')
        wait_until(lambda: len(bag_dirs(data)) == 2, 30, 'recovery at restart')
        wait_until(lambda: b'recovered episode' in (tmp_path / 'writer2.log').read_bytes(),
                   10, 'recovery reported in the log')
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(15)
    root = DataRoot(data)
    metas = root.load_index()
    assert [(m.client_episode, m.status) for m in metas] == [('whole', 'complete'),
                                                             ('cut', 'incomplete')]
    assert 0 < metas[1].frames <= 30
    assert {m.episode_id for m in metas} == set(bag_dirs(data))
    assert os.listdir(data / '.incoming') == []
    with EpisodeReader(root.episode(metas[0].episode_id)) as reader:
        assert len(reader.frames()) == 12
    with EpisodeReader(root.episode(metas[1].episode_id)) as reader:
        assert len(reader.frames()) == metas[1].frames


def test_recorded_type_hashes_are_those_of_the_ros_types(ros_context: Context) -> None:
    """The bags carry rosbags' type hashes: they must equal Jazzy's, or ros2 bag play and
    Foxglove would reject the types."""
    from rclpy.node import Node

    from robopocket_ros.dataset.cdr import TYPESTORE
    from robopocket_ros.nodes.kit.graph import message_class

    types = sorted({'sensor_msgs/msg/CompressedImage', 'sensor_msgs/msg/CameraInfo',
                    'geometry_msgs/msg/PoseStamped', 'sensor_msgs/msg/JointState',
                    'diagnostic_msgs/msg/DiagnosticStatus', 'std_msgs/msg/Header',
                    'std_msgs/msg/String',
                    'diagnostic_msgs/msg/DiagnosticArray', 'nav_msgs/msg/Path',
                    'visualization_msgs/msg/MarkerArray'})
    node = Node('hashes', context=ros_context)
    for i, msgtype in enumerate(types):
        node.create_publisher(message_class(msgtype), f'/hash_{i}', 1)
    got = {t: str(node.get_publishers_info_by_topic(f'/hash_{i}')[0].topic_type_hash)
           for i, t in enumerate(types)}
    assert got == {t: TYPESTORE.hash_rihs01(t) for t in types}


def test_a_start_and_stop_with_no_frame_leave_nothing_on_disk(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    bridge = FakeBridge(ros_context)
    writer = writer_node(ros_context, data)
    try:
        with spinning(executor, bridge.node, writer):
            bridge.latched(time.time_ns())
            wait_until(bridge.writer_matched, 15, 'writer subscribed')
            bridge.event('start', 'empty', time.time_ns())
            wait_until(lambda: len(bridge.acks) == 1, 10, 'start acked')
            bridge.event('stop', 'empty', time.time_ns(), frames=0)
            wait_until(lambda: len(bridge.acks) == 2, 10, 'stop acked')
    finally:
        writer.destroy_node()
    assert [(a['status'], a['reason']) for a in bridge.acks] == [
        ('recording', ''), ('discarded', 'no frames were recorded')]
    for sub in ('episodes', '.incoming', 'quarantine'):
        assert os.listdir(data / sub) == []
    assert DataRoot(data).load_index() == []


def test_a_start_flood_from_one_device_leaves_no_empty_episode_and_spares_another(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    flood = FakeBridge(ros_context, device='pocket_flood', extras=())
    phone = FakeBridge(ros_context, device='pocket_right', extras=())
    writer = writer_node(ros_context, data)
    try:
        with spinning(executor, flood.node, phone.node, writer):
            wait_until(lambda: flood.writer_matched() and phone.writer_matched(), 15,
                       'writer subscribed to both devices')
            start = time.time_ns()
            phone.event('start', 'take', start)
            for i in range(200):                 # 200 starts in about a second
                flood.event('start', f'flood-{i}', time.time_ns())
                if i < 30:
                    phone.frame(start + (i + 1) * PERIOD, 0.01 * i, 0.0)
                time.sleep(0.005)
                if i == 100:
                    stopped = time.monotonic()
                    phone.event('stop', 'take', time.time_ns(), frames=30)
            wait_until(lambda: len(phone.acks) == 2, 10, 'the phone\'s stop acked')
            print(f'stop ack {time.monotonic() - stopped:.2f} s after the stop (sent during '
                  'the flood)')
            wait_until(lambda: len(flood.acks) >= 2, 10, 'the flood acked')
    finally:
        writer.destroy_node()
    assert [(a['action'], a['status'], a['frames']) for a in phone.acks] == [
        ('start', 'recording', 0), ('stop', 'saved', 30)]
    assert {a['status'] for a in flood.acks} <= {'recording', 'discarded'}
    assert [a['reason'] for a in flood.acks if a['status'] == 'discarded'] == [
        'no frames were recorded'] * sum(a['status'] == 'discarded' for a in flood.acks)
    metas = DataRoot(data).load_index()
    assert [(m.device, m.status, m.frames) for m in metas] == [('pocket_right', 'complete', 30)]
    assert bag_dirs(data) == [metas[0].episode_id]
    assert os.listdir(data / '.incoming') == os.listdir(data / 'quarantine') == []


def test_two_phones_recording_overlapping_takes_each_get_their_own_topics_only(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    left, right = FakeBridge(ros_context, 'pocket_left'), FakeBridge(ros_context, 'pocket_right')
    writer = writer_node(ros_context, data)
    try:
        with spinning(executor, left.node, right.node, writer):
            wait_until(lambda: left.writer_matched() and right.writer_matched(), 15,
                       'writer subscribed to both devices')
            t0 = time.time_ns()
            left.event('start', 'l', t0)
            for i in range(20):
                if i == 5:
                    right.event('start', 'r', time.time_ns())
                stamp = time.time_ns()
                left.frame(stamp, 0.01 * i, 0.0)
                right.frame(stamp, -0.01 * i, 0.0)
                time.sleep(0.01)
            left.event('stop', 'l', time.time_ns(), frames=20)
            for _ in range(5):
                right.frame(time.time_ns(), 0.3, 0.0)
                time.sleep(0.01)
            right.event('stop', 'r', time.time_ns(), frames=20)
            wait_until(lambda: len(left.acks) == 2 and len(right.acks) == 2, 10, 'both saved')
    finally:
        writer.destroy_node()
    assert [a['status'] for a in left.acks + right.acks] == ['recording', 'saved'] * 2
    metas = {m.device: m for m in DataRoot(data).load_index()}
    assert {d: (m.status, m.frames) for d, m in metas.items()} == {
        'pocket_left': ('complete', 20), 'pocket_right': ('complete', 20)}
    for device, meta in metas.items():
        with Reader(data / 'episodes' / meta.episode_id) as reader:
            assert {c.topic.split('/')[1] for c in reader.connections
                    if c.topic not in ('/tf', '/tf_static')} == {device}


def test_an_idle_device_keeps_one_subscription_and_is_recorded_again_when_back(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    bridge = FakeBridge(ros_context)
    writer = writer_node(ros_context, data, idle_device_s=1.0)
    try:
        with spinning(executor, bridge.node, writer):
            bridge.latched(time.time_ns())
            wait_until(bridge.writer_matched, 15, 'writer subscribed')
            subscribed = writer.subscribed_topics()
            record(bridge, 'before', 5)
            wait_until(lambda: len(bridge.acks) == 2, 10, 'first take saved')
            wait_until(lambda: writer.subscribed_topics() == 1, 10, 'idle: tcp_pose only')
            assert not writer.ready_for(DEV) and not bridge.writer_matched()
            bridge.frame(time.time_ns(), 0.0, 0.0)          # the phone is back
            wait_until(lambda: bridge.writer_matched()          # discovery goes topic by
                       and writer.subscribed_topics() == subscribed, 15,  # topic
                       'writer subscribed again to every topic')
            record(bridge, 'after', 7)
            wait_until(lambda: len(bridge.acks) == 4, 10, 'second take saved')
            bridge.node.destroy_node()                      # the device is gone for good
            wait_until(lambda: writer.subscribed_topics() == 0, 15, 'device forgotten')
    finally:
        writer.destroy_node()
    assert [(a['status'], a['frames']) for a in bridge.acks[1::2]] == [('saved', 5), ('saved', 7)]
    metas = DataRoot(data).load_index()
    assert [(m.client_episode, m.status) for m in metas] == [('before', 'complete'),
                                                             ('after', 'complete')]
    with EpisodeReader(data / 'episodes' / metas[1].episode_id) as reader:
        assert reader.robot_base() is not None   # latched state was re-delivered


def test_the_topic_caps_hold(ros_context: Context, executor: SingleThreadedExecutor,
                             tmp_path: Path) -> None:
    greedy = FakeBridge(ros_context, 'pocket_greedy', extras=('a', 'b', 'c', 'd'))
    late = FakeBridge(ros_context, 'pocket_late', extras=())
    writer = writer_node(ros_context, tmp_path / 'data', max_topics=20, max_extras=2)
    try:
        with spinning(executor, greedy.node, late.node, writer):
            wait_until(lambda: writer.ready_for('pocket_greedy'), 15, 'first device found')
            wait_until(lambda: writer.subscribed_topics() == 8 + 2, 15, 'its topics subscribed')
            time.sleep(1.0)                     # ten more discovery passes
            assert writer.subscribed_topics() == 10
            assert sum(p.get_subscription_count() > 0 for p in greedy.extras.values()) == 2
            # 15 standard topics reserved + 2 extras: no room for a second device of 15
            assert not writer.ready_for('pocket_late')
            assert all(p.get_subscription_count() == 0 for p in late.streams())
    finally:
        writer.destroy_node()
