"""Instant policy iteration end to end, every node its own process on loopback.

A reference phone records a correction; the dataset writer saves it; the trainer picks it
up and trains on it; the new weights reach the inference node over DDS; the phone's next
foresight comes from the new version. Then the trainer is SIGKILLed mid-run: inference
keeps serving, and the restarted trainer resumes from its last published version.
"""

from __future__ import annotations

import asyncio
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import free_port
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray

from robopocket_ros.domain.camera import CameraModel
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.msg_adapters.events import json_from_msg
from robopocket_ros.msg_adapters.model import checkpoint_from_msg
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED
from robopocket_ros.phone import PhoneClient, connect_retrying
from robopocket_ros.policy import DiffusionModel, Normalizer, PolicyConfig
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.protocol import Foresight
from robopocket_ros.util.launcher import Supervisor, default_spec
from robopocket_ros.wire import topics

TOKEN = 'loop-token-7c1d'
DEVICE = 'pocket_loop'
CAMERA = CameraModel('fisheye', 640, 480, 300.0, 300.0, 320.0, 240.0, (0.1, 0.01, 0.0, 0.0))
SPEC = ObservationSpec(image_size=None, tcp_pose=True, gripper=True)
BASE_VERSION = 'base-loop-1'
SYNC_EVERY = 5


def _base_checkpoint(path: Path) -> Path:
    config = PolicyConfig(observation=SPEC, down_dims=(16, 32), step_embed_dim=16, n_groups=4)
    model = DiffusionModel(config)
    normalizer = Normalizer.fit(-np.ones(10), np.ones(10), np.zeros(10), np.ones(10))
    return Checkpoint(config, normalizer, dict(model.state_dict()), BASE_VERSION).save(path)


class StatusWatch:
    """Collects /trainer/status and the published model versions in a background thread."""

    def __init__(self, context: Context, executor: SingleThreadedExecutor) -> None:
        self.node = Node('status_watch', context=context)
        self.statuses: list[dict[str, Any]] = []
        self.versions: list[str] = []
        self.node.create_subscription(
            String, topics.TRAINER_STATUS, lambda m: self.statuses.append(json_from_msg(m)),
            EVENTS)
        self.node.create_subscription(
            UInt8MultiArray, topics.MODEL_CHECKPOINT,
            lambda m: self.versions.append(Checkpoint.from_bytes(checkpoint_from_msg(m)).version),
            LATCHED)
        executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, args=(executor,), daemon=True)
        self._thread.start()

    def _spin(self, executor: SingleThreadedExecutor) -> None:
        while not self._stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.node.destroy_node()


@pytest.fixture
def system(tmp_path: Path, ros_env: dict[str, str]) -> Iterator[tuple[Supervisor, int, Path]]:
    data_root = tmp_path / 'data'
    base = _base_checkpoint(tmp_path / 'base.ckpt')
    port = free_port()
    specs = [
        default_spec('phone_bridge', {'bridge.host': '127.0.0.1', 'bridge.port': str(port),
                                      'bridge.token': TOKEN}),
        default_spec('dataset_writer', {'data_root': str(data_root)}),
        default_spec('inference', {'device': 'cpu'}),
        default_spec('trainer', {'data_root': str(data_root), 'base_checkpoint': str(base),
                                 'online.sync_every': str(SYNC_EVERY),
                                 'online.batch_size': '8', 'online.rescan_s': '60.0'}),
    ]
    supervisor = Supervisor(specs, env=ros_env, log_dir=tmp_path / 'logs')
    supervisor.start()
    try:
        yield supervisor, port, data_root
    finally:
        codes = supervisor.stop()
        assert all(code == 0 for name, code in codes.items() if name != 'trainer'), codes


async def _connect(port: int, deadline_s: float = 60.0) -> PhoneClient:
    return await connect_retrying(
        lambda: PhoneClient(f'ws://127.0.0.1:{port}/v1', TOKEN, DEVICE, CAMERA), deadline_s)


async def _foresight_from(phone: PhoneClient, accept: Any, timeout_s: float,
                          pose_x: float = 0.0) -> Foresight:
    """Stream still frames at 20 Hz until a foresight satisfying ``accept`` arrives."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        await phone.send_frame((pose_x, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0), gripper_width=0.04)
        await asyncio.sleep(0.05)
        while not phone.foresight.empty():
            foresight = phone.foresight.get_nowait()
            if accept(foresight):
                return foresight
    raise AssertionError(f'no matching foresight within {timeout_s} s')


async def _record_correction(phone: PhoneClient) -> str:
    episode = await phone.start_episode(kind='correction', task='loop')
    ack = await asyncio.wait_for(phone.episode_ack.get(), 10)
    assert (ack.episode, ack.status) == (episode, 'recording')
    for i in range(40):
        await phone.send_frame((0.005 * i, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
                               gripper_width=0.04 - 0.0005 * i)
        await asyncio.sleep(0.1)
    await phone.stop_episode(episode, kind='correction')
    while True:
        ack = await asyncio.wait_for(phone.episode_ack.get(), 10)
        if ack.action == 'stop':
            assert ack.status == 'saved', ack
            assert ack.frames == 40
            return episode


def _step(version: str) -> int:
    return int(version.rsplit('-s', 1)[1])


def test_correction_reaches_foresight_and_trainer_resumes_after_sigkill(
        system: tuple[Supervisor, int, Path], ros_context: Context,
        executor: SingleThreadedExecutor) -> None:
    supervisor, port, data_root = system
    watch = StatusWatch(ros_context, executor)

    async def scenario() -> dict[str, Any]:
        phone = await _connect(port)
        try:
            base = await _foresight_from(phone, lambda f: f.model_version == BASE_VERSION, 90)
            assert len(base.poses) == 16
            await _record_correction(phone)
            picked_up_at = len(watch.statuses)
            new = await _foresight_from(
                phone, lambda f: (f.model_version or '').startswith('online-'), 120)
            # The trainer's status travels apart from the model: on a loaded machine it can
            # reach us after the new model's foresight.
            await asyncio.to_thread(_wait_for, lambda: any(
                s['drawn'] for s in watch.statuses[picked_up_at:]), 60)
            after_pickup = watch.statuses[picked_up_at:]
            # Kill the trainer mid-run; the phone keeps getting foresight meanwhile.
            os.killpg(supervisor.processes['trainer'].pid, signal.SIGKILL)
            supervisor.processes['trainer'].wait(10)
            published = list(watch.versions)
            saved = Checkpoint.load(data_root / 'trainer' / 'latest.ckpt')
            served = await _foresight_from(phone, lambda f: True, 30)
            supervisor.restart('trainer')
            watch.statuses.clear()
            published_before = len(watch.versions)
            await asyncio.to_thread(_wait_for, lambda: any(
                s['resumed'] for s in watch.statuses), 120)
            return {'new': new, 'after_pickup': after_pickup, 'published': published,
                    'saved': saved, 'served': served,
                    'resumed': list(watch.statuses),
                    'republished': watch.versions[published_before:]}
        finally:
            await phone.close()

    try:
        result = asyncio.run(scenario())
    finally:
        watch.close()
    correction_samples = max(s['drawn'].get(ep, 0) for s in result['after_pickup']
                             for ep in s['drawn']) if result['after_pickup'] else 0
    assert correction_samples > 0, 'the batches after the pickup held no correction samples'
    assert result['new'].model_version != BASE_VERSION
    assert result['served'].model_version is not None
    # The restart resumes from its newest saved model: the last one it published, or the one
    # it had saved and was about to publish when it was killed.
    saved, published = result['saved'], result['published']
    saved_step = saved.training['step']
    assert saved.version in published or saved_step == _step(published[-1]) + SYNC_EVERY
    assert saved_step >= _step(published[-1])
    resumed = [s for s in result['resumed'] if s['resumed']]
    assert {s['started_from'] for s in resumed} == {saved.version}
    assert min(s['step'] for s in resumed) >= saved_step
    assert all(_step(v) >= saved_step for v in result['republished'])


def _wait_for(predicate: Any, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f'condition not met within {timeout_s} s')
        time.sleep(0.1)
