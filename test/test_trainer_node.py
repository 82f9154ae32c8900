"""Trainer node through DDS: an announced correction is trained on and new weights go out."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest
from conftest import spin_until
from dataset_helpers import line_episode, make_meta, write_episode
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String, UInt8MultiArray
from test_online_training import SPEC, START

from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.msg_adapters.events import json_from_msg, json_to_msg
from robopocket_ros.msg_adapters.model import checkpoint_from_msg
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED
from robopocket_ros.nodes.trainer import TrainerNode
from robopocket_ros.policy import DiffusionModel, Normalizer, PolicyConfig
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.wire import topics


@pytest.fixture
def root_and_base(tmp_path: Path) -> tuple[DataRoot, Path]:
    root = DataRoot(tmp_path / 'data')
    root.acquire()
    meta = make_meta('demo_a', start_ns=START, kind='demo')
    write_episode(root, meta, line_episode('pocket_left', START, 60, images=False))
    config = PolicyConfig(observation=SPEC, down_dims=(16, 32), step_embed_dim=16, n_groups=4)
    stats = SampleDataset(root.episodes(), SPEC).stats()
    model = DiffusionModel(config)
    base = Checkpoint(config, Normalizer.from_stats(stats), dict(model.state_dict()), 'base-v1')
    return root, base.save(tmp_path / 'base.ckpt')


def test_announced_correction_is_trained_on_and_new_weights_are_published(
        ros_context: Context, executor: SingleThreadedExecutor,
        root_and_base: tuple[DataRoot, Path]) -> None:
    root, base = root_and_base
    trainer = TrainerNode(context=ros_context, parameter_overrides=[
        Parameter('data_root', value=str(root.root)),
        Parameter('base_checkpoint', value=str(base)),
        Parameter('online.sync_every', value=5), Parameter('online.batch_size', value=8),
        Parameter('online.rescan_s', value=60.0)])
    probe = Node('probe', context=ros_context)
    versions: list[str] = []
    statuses: list[dict[str, object]] = []
    probe.create_subscription(
        UInt8MultiArray, topics.MODEL_CHECKPOINT,
        lambda m: versions.append(Checkpoint.from_bytes(checkpoint_from_msg(m)).version), LATCHED)
    probe.create_subscription(String, topics.TRAINER_STATUS,
                              lambda m: statuses.append(json_from_msg(m)), EVENTS)
    announce = probe.create_publisher(String, topics.DATASET_EPISODES, EVENTS)
    executor.add_node(trainer)
    executor.add_node(probe)
    try:
        spin_until(executor, lambda: versions == ['base-v1'], 30, 'the base model')
        spin_until(executor, lambda: bool(statuses) and
                   statuses[-1]['state'] == 'waiting_for_corrections', 30, 'idle status')
        # training runs below the node's other threads (`nice`, 10 by default)
        assert trainer._worker.native_id is not None
        assert os.getpriority(os.PRIO_PROCESS, trainer._worker.native_id) == min(
            19, os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) + 10)
        meta = make_meta('fix_1', start_ns=START + 20 * 10**9, kind='correction')
        write_episode(root, meta, line_episode('pocket_left', meta.start_ns, 30, images=False))
        announce.publish(json_to_msg({'episode': 'fix_1', 'kind': 'correction'}))
        spin_until(executor, lambda: len(versions) >= 2, 60, 'a finetuned model')
        assert versions[1].startswith('online-') and versions[1].endswith('-s5')
        spin_until(executor, lambda: statuses[-1]['step'] >= 5, 30, 'status after training')
        drawn = statuses[-1]['drawn']
        assert isinstance(drawn, dict) and drawn['fix_1'] >= 5 * 4
        # online.sync_every is live: the next models come every 3 steps, not every 5.
        assert trainer.set_parameters([Parameter('online.sync_every', value=3)])[0].successful
        assert not trainer.set_parameters([Parameter('online.lr', value=0.1)])[0].successful

        def step(version: str) -> int:
            return int(version.rsplit('-s', 1)[1])

        spin_until(executor, lambda: any(step(v) % 3 == 0 and step(v) % 5 for v in versions[2:]),
                   60, 'a model at a multiple of 3 steps')
    finally:
        executor.remove_node(trainer)
        trainer.destroy_node()
        probe.destroy_node()
