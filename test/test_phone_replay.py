"""``robopocket phone --replay``: a bag recorded from the bridge streams back identically."""

from __future__ import annotations

import argparse
import asyncio
import threading

import numpy as np
from bridge_rig import JPEG, TOKEN, Collector, phone, running_bridge
from conftest import free_port, wait_until
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, JointState

from robopocket_ros.cli import phone as phone_cli
from robopocket_ros.dataset import DataRoot, EpisodeMeta
from robopocket_ros.msg_adapters.time import from_time_msg
from robopocket_ros.nodes.kit.qos import LATCHED, RECORD_SUB
from robopocket_ros.wire.decode import pose_of

TYPES = {
    'tcp_pose': (PoseStamped, 'geometry_msgs/msg/PoseStamped', RECORD_SUB),
    'gripper': (JointState, 'sensor_msgs/msg/JointState', RECORD_SUB),
    'camera/image/compressed': (CompressedImage, 'sensor_msgs/msg/CompressedImage', RECORD_SUB),
    'camera/camera_info': (CameraInfo, 'sensor_msgs/msg/CameraInfo', LATCHED),
    'robot_base': (PoseStamped, 'geometry_msgs/msg/PoseStamped', LATCHED),
}
FRAMES = 20


def _pose(i: int) -> tuple[float, ...]:
    angle = 0.05 * i
    return (0.01 * i, 1.2, -0.3 - 0.02 * i, 0.0, float(np.sin(angle / 2)), 0.0,
            float(np.cos(angle / 2)))


def test_replayed_episode_republishes_the_recorded_tcp_poses(ros_context, executor, tmp_path):
    col = Collector(ros_context, executor)
    raw: list[tuple[str, str, bytes]] = []
    lock = threading.Lock()
    for name, (msg_type, type_name, qos) in TYPES.items():
        def record(data: bytes, name: str = name, type_name: str = type_name) -> None:
            with lock:
                raw.append((f'/pocket_left/{name}', type_name, data))
        col.node.create_subscription(msg_type, f'/pocket_left/{name}', record, qos, raw=True)
    copies = col.watch('/pocket_copy/tcp_pose', PoseStamped)
    copy_grips = col.watch('/pocket_copy/gripper', JointState)
    copy_images = col.watch('/pocket_copy/camera/image/compressed', CompressedImage)
    originals = col.watch('/pocket_left/tcp_pose', PoseStamped)
    port = free_port()
    with running_bridge(ros_context, executor, port):
        async def record_episode() -> None:
            async with phone(port) as p:
                await p.send_robot_base((1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0))
                for i in range(FRAMES):
                    await p.send_frame(_pose(i), gripper_width=0.002 * i,
                                       image=JPEG if i % 2 == 0 else None)
                    await asyncio.sleep(1 / 30)
                await asyncio.to_thread(wait_until, lambda: len(originals) == FRAMES, 10.0,
                                        'recorded frames')
        asyncio.run(record_episode())
        wait_until(lambda: len(raw) == 2 * FRAMES + FRAMES // 2 + 2, 10.0, 'raw messages')

        root = DataRoot(tmp_path)
        root.acquire()
        writer = root.begin(EpisodeMeta(episode_id='ep-0001', device='pocket_left',
                                        start_ns=1, task='sort'))
        for k, (topic, type_name, data) in enumerate(raw):
            writer.write(topic, type_name, data, 1_000 + k)
        record = writer.finish('complete', 2_000 + len(raw))
        root.release()

        args = argparse.Namespace(replay=str(record.path), url=f'ws://127.0.0.1:{port}/v1',
                                  token=TOKEN, device='pocket_copy', source_device=None,
                                  speed=1.0, no_record=True, ack_timeout=1.0)
        assert phone_cli.run(args) == 0
        wait_until(lambda: len(copies) == FRAMES and len(copy_grips) == FRAMES, 10.0,
                   'replayed frames')
    for original, copy in zip(originals, copies, strict=True):
        np.testing.assert_allclose(pose_of(copy)[0],
                                   pose_of(original)[0], atol=1e-9)
    assert [round(g.position[0], 9) for g in copy_grips] == [round(0.002 * i, 9)
                                                             for i in range(FRAMES)]
    assert len(copy_images) == FRAMES // 2
    assert all(bytes(m.data) == JPEG for m in copy_images)
    recorded_gaps = np.diff([from_time_msg(m.header.stamp) for m in originals])
    replayed_gaps = np.diff([from_time_msg(m.header.stamp) for m in copies])
    np.testing.assert_allclose(replayed_gaps, recorded_gaps, atol=2e6)
