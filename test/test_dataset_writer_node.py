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
from writer_rig import FakeBridge, writer_node

from robopocket_ros.dataset import DataRoot, EpisodeReader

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
    for name, frames in zip(dirs, (20, 15), strict=True):
        with Reader(data / 'episodes' / name) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
            qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        want = {f'/{DEV}/{k}': frames if v is None else v for k, v in expected.items()}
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


def _start_writer(data: Path, env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, '-m', 'nodes.dataset_writer', '--ros-args',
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

    from nodes.kit import message_class
    from robopocket_ros.dataset.cdr import TYPESTORE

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
