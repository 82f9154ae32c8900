"""Observation parity (docs/design.md, The observation contract): a recorded episode replayed
through the live path gives the same policy observations as the dataset reader gives for it.

Recording: a simulated phone (images and the ``sim_state`` extras stream) through the real
phone bridge into the real dataset writer. Reader side: ``EpisodeReader.frames()`` →
``build_observation``. Live side: the bag played by the real bag_replay node over DDS into
an in-process inference node (FrameJoin, DeviceSession, InferenceServer) serving a
policy that needs image + TCP + gripper + ``sim_state``; the observations it builds are
heard through the server's listener hook. Every frame the live path queried must give the
same image bytes and exactly the same low-dim vector as the reader's frame of that stamp.
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path
from typing import Any

import numpy as np
import torch
from bridge_rig import TOKEN, running_bridge
from conftest import free_port, spinning, wait_until
from dataset_helpers import bag_dirs
from policy_helpers import tiny_image_config, tiny_model
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from writer_rig import writer_node

from robopocket_ros.dataset import EpisodeReader
from robopocket_ros.domain.observation import Observation, ObservationSpec, build_observation
from robopocket_ros.inference import QueryResult
from robopocket_ros.nodes.bag_replay import BagReplayNode
from robopocket_ros.nodes.inference import InferenceNode
from robopocket_ros.policy import Checkpoint, Normalizer
from robopocket_ros.sim import SIM_STATE_DIM, SIM_STATE_EXTRA, ExpertConfig
from robopocket_ros.sim.phone import SimPhone, SimPhoneConfig
from robopocket_ros.wire import topics

DEV = 'sim_phone'
STREAMS = (topics.IMAGE, topics.TCP_POSE, topics.GRIPPER, topics.EPISODE,
           topics.ROBOT_BASE, f'{topics.EXTRAS_PREFIX}{SIM_STATE_EXTRA}')
SPEC = ObservationSpec(image_size=32, tcp_pose=True, gripper=True, extras=(SIM_STATE_EXTRA,))


def _record_episode(context: Context, executor: SingleThreadedExecutor, data: Path) -> Path:
    """One short expert demo through the real bridge and writer; the episode bag's path."""
    port = free_port()
    writer = writer_node(context, data)
    executor.add_node(writer)
    config = SimPhoneConfig(device=DEV, user='sim', scene='table_1', max_steps=8,
                            settle_steps=1, expert=ExpertConfig(speed=0.6, gripper_steps=2))
    try:
        with running_bridge(context, executor, port):
            async def go() -> None:
                async with SimPhone(f'ws://127.0.0.1:{port}/v1', TOKEN, config) as phone:
                    for _ in range(200):                        # at most 20 s
                        if writer.ready_for(DEV, STREAMS):
                            break
                        await phone.hold(1)
                    await phone.record_demo(3)

            asyncio.run(go())
    finally:
        executor.remove_node(writer)
        writer.destroy_node()
    (name,) = bag_dirs(data)
    return data / 'episodes' / name


def _checkpoint(path: Path) -> None:
    """A policy over image + TCP + gripper + sim_state that re-queries on every frame
    (exec_horizon 1 of 1 ms)."""
    cfg = tiny_image_config(observation=SPEC, extras_dims={SIM_STATE_EXTRA: SIM_STATE_DIM},
                            exec_horizon=1, action_dt=0.001)
    low_dim = 10 + SIM_STATE_DIM
    lo, hi = -np.ones(10), np.ones(10)
    lo[9], hi[9] = 0.0, 0.085
    norm = Normalizer.fit(lo, hi, np.zeros(low_dim), np.ones(low_dim))
    Checkpoint(cfg, norm, tiny_model(cfg).state_dict(), 'parity-v1').save(path)


def _live_observations(context: Context, executor: SingleThreadedExecutor, bag: Path,
                       ckpt: Path) -> dict[int, Observation]:
    """Replay ``bag`` (stamps as recorded) into an inference node; the observations its
    queries were built from, by frame stamp."""
    heard: dict[int, Observation] = {}
    lock = threading.Lock()

    def listen(result: QueryResult) -> None:
        assert result.observation is not None, result.error
        with lock:
            heard[result.request.frame.stamp_ns] = result.observation

    params: dict[str, Any] = {'device': 'cpu', 'discovery_period_s': 0.1,
                              'checkpoint': str(ckpt), 'rules.policy': 'time',
                              'rules.query_outside_episodes': True, 'devices': [DEV]}
    inference = InferenceNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])
    inference.server.add_listener(listen)
    replay = None
    try:
        with spinning(executor, inference):
            wait_until(lambda: inference.server.version == 'parity-v1', 30.0, 'model loaded')
            replay = BagReplayNode(context=context, parameter_overrides=[
                Parameter('path', value=str(bag)), Parameter('remap_stamps', value=False),
                Parameter('rate', value=0.5), Parameter('delay_s', value=1.5),
                Parameter('exit_when_done', value=False)])
            wait_until(lambda: DEV in inference.devices
                       and SIM_STATE_EXTRA in inference.devices[DEV].intake.extras, 10.0,
                       'inference subscribed to the replayed topics')
            wait_until(replay.done.is_set, 30.0, 'replay done')
            session = inference.devices[DEV].session
            wait_until(lambda: session.in_flight is None, 10.0, 'last query answered')
    finally:
        if replay is not None:
            replay.destroy_node()
        executor.remove_node(inference)
        inference.destroy_node()
    with lock:
        return dict(heard)


def test_replayed_episode_gives_the_live_path_the_observations_the_reader_gives(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    torch.set_num_threads(1)
    bag = _record_episode(ros_context, executor, tmp_path / 'data')
    ckpt = tmp_path / 'parity.ckpt'
    _checkpoint(ckpt)
    with EpisodeReader(bag) as reader:
        frames = reader.frames()
        base = reader.robot_base()
    assert base is not None
    assert all(f.jpeg is not None and SIM_STATE_EXTRA in f.extras for f in frames)
    offline = {f.stamp_ns: build_observation(SPEC, f, base) for f in frames}
    assert len(offline) == len(frames)

    live = _live_observations(ros_context, executor, bag, ckpt)

    assert set(live) <= set(offline)            # the live path saw only recorded frames
    compared = sorted(live)
    assert len(compared) >= 3, f'only {len(compared)} of {len(frames)} frames were queried'
    for stamp in compared:
        got, want = live[stamp], offline[stamp]
        assert got.image is not None and want.image is not None
        assert got.image.dtype == want.image.dtype and got.image.shape == want.image.shape
        assert got.image.tobytes() == want.image.tobytes(), stamp
        assert got.low_dim.dtype == want.low_dim.dtype == np.float32
        np.testing.assert_array_equal(got.low_dim, want.low_dim, err_msg=str(stamp))
    # The check can tell neighbouring frames apart: the scene moved between some of them,
    # so a frame given its neighbour's extras would differ.
    stamps = sorted(offline)
    index = {s: i for i, s in enumerate(stamps)}
    assert any(index[s] > 0 and not np.array_equal(
        offline[s].low_dim[10:], offline[stamps[index[s] - 1]].low_dim[10:]) for s in compared)
