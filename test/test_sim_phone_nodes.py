"""A simulated demo through the real phone bridge node and dataset writer (real DDS, bag)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
from bridge_rig import TOKEN, running_bridge
from conftest import free_port
from dataset_helpers import bag_dirs
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rosbags.rosbag2 import Reader
from writer_rig import writer_node

from robopocket_ros.dataset import EpisodeReader
from robopocket_ros.domain.observation import decode_jpeg
from robopocket_ros.sim import ExpertConfig, SimConfig, encode_sim_state
from robopocket_ros.sim.phone import DemoResult, SimPhone, SimPhoneConfig
from robopocket_ros.wire import topics

DEV = 'sim_phone'
STREAMS = (topics.IMAGE, topics.TCP_POSE, topics.GRIPPER, topics.EPISODE, 'extras/sim_state')


def test_simulated_demo_is_saved_as_a_bag_true_to_the_simulated_world(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    port = free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    config = SimPhoneConfig(device=DEV, user='sim', scene='table_1',
                            expert=ExpertConfig(speed=0.6, gripper_steps=2), image_every=2)
    try:
        with running_bridge(ros_context, executor, port):
            async def go() -> tuple[SimPhone, DemoResult]:
                async with SimPhone(f'ws://127.0.0.1:{port}/v1', TOKEN, config) as phone:
                    for _ in range(200):                        # at most 20 s
                        if writer.ready_for(DEV, STREAMS):
                            break
                        await phone.hold(1)
                    return phone, await phone.record_demo(7)

            phone, demo = asyncio.run(go())
    finally:
        writer.destroy_node()
    assert demo.score.points == 9
    assert (demo.ack.status, demo.ack.frames) == ('saved', demo.last_seq - demo.first_seq + 1)
    assert demo.last_seq - demo.first_seq + 1 == 3 * (demo.steps + config.settle_steps)
    (name,) = bag_dirs(data)
    with EpisodeReader(data / 'episodes' / name) as reader:
        meta = reader.meta
        frames = reader.frames()
        base = reader.robot_base()
    assert (meta.client_episode, meta.kind, meta.task, meta.scene, meta.user) == (
        demo.episode, 'demo', 'block_sorting', 'table_1', 'sim')
    assert base is not None
    assert base == pytest.approx(SimConfig().robot_base_pose(), abs=1e-9)
    states = [phone.state_of(seq) for seq in range(demo.first_seq, demo.last_seq + 1)]
    with Reader(data / 'episodes' / name) as bag:
        counts = {c.topic: c.msgcount for c in bag.connections}
    n = len(states)
    assert counts[f'/{DEV}/tcp_pose'] == counts[f'/{DEV}/extras/sim_state'] == n
    assert abs(counts[f'/{DEV}/camera/image/compressed'] - n / 2) <= 1   # image_every=2
    assert frames[-1].jpeg is not None
    assert decode_jpeg(frames[-1].jpeg).shape == (480, 640, 3)
    # The bag's frames are the world's states, frame by frame.
    assert len(frames) == len(states)
    for frame, state in zip(frames, states, strict=True):
        assert state is not None
        assert frame.tcp_pose == pytest.approx(state.tcp, abs=1e-6)
        assert frame.gripper_width == pytest.approx(state.width, abs=1e-6)
    # Extras are stamped like the pose, so the reader attaches each to its own frame.
    for frame, state in zip(frames, states, strict=True):
        assert state is not None
        np.testing.assert_allclose(frame.extras['sim_state'], encode_sim_state(state),
                                   atol=1e-6)
