"""Trainer node: online finetuning on arriving corrections, new weights to inference.

Listens to ``/dataset/episodes`` (and rescans the dataset index as a fallback), trains in a
worker thread so the executor is never starved, publishes every ``sync_every`` steps the
model on ``/model/checkpoint`` (checkpoint bytes, reliable + transient local: no shared
filesystem needed) and its state on ``/trainer/status`` (JSON, once a second).
Inference first: while an inference node says on ``/inference/busy`` that it runs or holds
queries, the training thread pauses before its next step (``online.yield_to_inference``,
at most ``online.yield_max_s`` per pause).

Where the writer's data root is not this trainer's (``/dataset/source`` names another root
id), the trainer mirrors the writer's finished episodes into its own ``data_root`` over the
URL the writer serves them at (docs/deployment.md).
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray

from robopocket_ros.dataset import DataRoot, DatasetError, EpisodeRecord
from robopocket_ros.dataset.remote.access import client_tls, read_token_file
from robopocket_ros.dataset.remote.mirror import EpisodeMirror, MirrorWorker
from robopocket_ros.msg_adapters.errors import AdapterError
from robopocket_ros.msg_adapters.events import json_from_msg, json_to_msg
from robopocket_ros.msg_adapters.model import checkpoint_to_msg
from robopocket_ros.nodes.kit.parameters import declare_config
from robopocket_ros.nodes.kit.qos import EVENTS, LATCHED
from robopocket_ros.nodes.kit.runner import run_node
from robopocket_ros.nodes.kit.worker import NodeWorker
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.training.online import (
    LATEST_CHECKPOINT,
    OnlineConfig,
    OnlineFinetuner,
    OnlineStatus,
)
from robopocket_ros.training.yielding import InferenceGate
from robopocket_ros.util.config_meta import setting
from robopocket_ros.wire import topics

NODE_NAME = 'trainer'


@dataclass
class TrainerConfig:
    """Parameters of the trainer node (defaults also in config/trainer.yaml)."""

    data_root: str = setting('~/robopocket_data', 'dataset directory the dataset_writer fills')
    base_checkpoint: str = setting('', 'checkpoint to finetune from (robopocket train output)')
    state_dir: str = setting('', 'where the trainer keeps its resume state; empty: '
                             '<data_root>/trainer')
    torch_threads: int = setting(1, 'torch CPU threads for training (0: torch default)',
                                 range=(0, 256))
    nice: int = setting(10, 'how much lower the training thread runs than the rest of '
                        'the node (a Linux nice increment): inference, the bridge and the '
                        'writer come first on a shared workstation; 0: same priority',
                        range=(0, 19))
    mirror_retry_s: float = setting(2.0, "when the writer's episodes are mirrored from "
                                    'another host: seconds between tries while it is '
                                    'unreachable', range=(0.1, 600.0))
    mirror_token_file: str = setting(
        '', "file holding the token of the writer's episode server (its serve.token_file); "
        "'': none")
    mirror_ca_file: str = setting(
        '', "the writer's certificate (its serve.tls_cert) to trust for an https episode "
        "server; '': the system's certificate authorities")
    online: OnlineConfig = field(default_factory=OnlineConfig)


LIVE = frozenset({'online.sync_every', 'online.sync_after_new', 'online.rescan_s',
                  'online.max_steps', 'online.yield_to_inference', 'online.yield_max_s'})
"""Parameters applied while running, from the next training step or index scan."""


class TrainerNode(Node):
    """Wires OnlineFinetuner to ROS: announcements in, checkpoints and status out."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)  # type: ignore[arg-type]
        self.config = declare_config(self, TrainerConfig, live=LIVE, apply=self._reconfigure)
        cfg = self.config
        import torch

        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        data_root = Path(cfg.data_root).expanduser()
        self._checkpoint_pub = self.create_publisher(
            UInt8MultiArray, topics.MODEL_CHECKPOINT, LATCHED)
        self._status_pub = self.create_publisher(String, topics.TRAINER_STATUS, EVENTS)
        self._base = Path(cfg.base_checkpoint).expanduser() if cfg.base_checkpoint else None
        self._state_dir = (Path(cfg.state_dir).expanduser() if cfg.state_dir
                           else data_root / 'trainer')
        self._online = cfg.online
        self._data_root = data_root
        self.finetuner: OnlineFinetuner | None = None
        self._waiting = OnlineStatus(state='starting')
        self.create_subscription(String, topics.DATASET_EPISODES, self._on_episode, EVENTS)
        self.create_subscription(String, topics.DATASET_SOURCE, self._on_source, LATCHED)
        self.gate = InferenceGate()
        self.create_subscription(String, topics.INFERENCE_BUSY, self._on_busy, EVENTS)
        self.mirror: MirrorWorker | None = None
        self._mirror_token = (read_token_file(cfg.mirror_token_file)
                              if cfg.mirror_token_file else None)
        self._mirror_tls = client_tls(cfg.mirror_ca_file) if cfg.mirror_ca_file else None
        self._mirror_root: DataRoot | None = None
        self._same_disk = False
        self.create_timer(1.0, self._publish_status)
        self._worker = NodeWorker(self.get_logger(), 'trainer', self._train,
                                  self._wake_finetuner).start()

    def _reconfigure(self, config: TrainerConfig) -> None:
        """Apply the LIVE parameters: the finetuner reads them at every step and scan."""
        self.config, self._online = config, config.online
        if self.finetuner is not None:
            self.finetuner.config = config.online
            self.finetuner.wake()

    def _resumable(self) -> bool:
        return (self._state_dir / LATEST_CHECKPOINT).is_file()

    def _wake_finetuner(self) -> None:
        if self.finetuner is not None:
            self.finetuner.wake()

    def _train(self, stopping: threading.Event) -> None:
        _lower_priority(self.config.nice)
        if self._base is None and not self._resumable():
            self.get_logger().warning('no base_checkpoint set: nothing to finetune; set it to '
                                      'the output of `robopocket train`')
        while not (self._resumable() or (self._base is not None and self._base.is_file())):
            self._waiting = OnlineStatus(state='waiting_for_base_checkpoint')
            if stopping.wait(self._online.rescan_s):
                return
        try:
            self.finetuner = OnlineFinetuner(
                self._data_root, self._base or self._state_dir / LATEST_CHECKPOINT,
                self._state_dir, self._online, self._publish_checkpoint, self.gate)
            self.finetuner.run(stopping)
        except Exception as exc:  # report it on the status topic and the log
            self.get_logger().fatal(f'training stopped: {exc!r}')
            self._waiting = OnlineStatus(state=f'failed: {exc}')
            self.finetuner = None

    def _on_episode(self, msg: String) -> None:
        try:
            episode_id = str(json_from_msg(msg)['episode'])
        except (AdapterError, KeyError, TypeError) as exc:
            self.get_logger().warning(f'ignoring a malformed /dataset/episodes message: {exc}')
            return
        self.get_logger().info(f'episode {episode_id} announced')
        if self.finetuner is not None:  # starts the pickup clock; mirrored: scans early
            self.finetuner.notify(episode_id)
        if self.mirror is not None:
            self.mirror.wake()

    def _on_busy(self, msg: String) -> None:
        """An inference node's queries in hand: the training thread waits on the gate."""
        try:
            report = json_from_msg(msg)
            self.gate.report(str(report['node']), int(report['queries']))
        except (AdapterError, KeyError, TypeError, ValueError) as exc:
            self.get_logger().warning(f'ignoring a malformed {topics.INFERENCE_BUSY} message: '
                                      f'{exc}', throttle_duration_sec=5.0)

    def _on_source(self, msg: String) -> None:
        """The writer's data root: the same as ours, or one to mirror from its URL."""
        try:
            source = json_from_msg(msg)
            root_id, url = str(source['root_id']), str(source['url'])
        except (AdapterError, KeyError, TypeError) as exc:
            self.get_logger().warning(f'ignoring a malformed /dataset/source message: {exc}')
            return
        local = DataRoot(self._data_root)
        if root_id and root_id == local.root_id():
            if not self._same_disk:
                self.get_logger().info(f'the dataset writer records into {local.root}: '
                                       'reading its episodes in place')
            self._same_disk = True
            return
        if not url:
            self.get_logger().warning(
                f"the dataset writer's data root (id {root_id}) is not {local.root} and it "
                'serves no episodes: set its serve.host, or this trainer\'s data_root to '
                "the writer's")
            return
        if self.mirror is not None:
            self.mirror.mirror.url = url.rstrip('/')
            self.mirror.wake()
            return
        try:
            local.acquire()          # the mirror is the writer of this trainer's root
        except (DatasetError, OSError) as exc:
            self.get_logger().error(f'cannot mirror the writer\'s episodes into {local.root}: '
                                    f'{exc}')
            return
        self._mirror_root = local
        self.mirror = MirrorWorker(EpisodeMirror(local, url, token=self._mirror_token,
                                                 tls=self._mirror_tls), self._mirrored,
                                   retry_s=self.config.mirror_retry_s,
                                   rescan_s=self._online.rescan_s)
        self.mirror.start()
        self.get_logger().info(f'mirroring the episodes of {url} into {local.root}')

    def _mirrored(self, record: EpisodeRecord) -> None:
        self.get_logger().info(f'episode {record.meta.episode_id} arrived from the writer '
                               'host')
        if self.finetuner is not None:
            self.finetuner.notify(record.meta.episode_id)

    def _publish_checkpoint(self, checkpoint: Checkpoint) -> None:
        msg = checkpoint_to_msg(checkpoint.to_bytes(include_training=False))
        self._checkpoint_pub.publish(msg)
        self.get_logger().info(f'published model {checkpoint.version} '
                               f'({len(msg.data) / 1e6:.1f} MB)')

    def _publish_status(self) -> None:
        status = self.finetuner.status if self.finetuner is not None else self._waiting
        report = status.to_dict()
        if self.mirror is not None:
            report['mirror'] = self.mirror.report()
        self._status_pub.publish(json_to_msg(report))

    def destroy_node(self) -> None:
        """Stop the training thread before the node goes."""
        self._worker.stop(10.0)
        if self.mirror is not None:
            self.mirror.stop()
        if self._mirror_root is not None:
            self._mirror_root.release()
        super().destroy_node()


def _lower_priority(increment: int) -> None:
    """Raise the calling thread's nice value by ``increment`` (Linux: per thread; torch's
    worker threads it starts inherit it). Raising is always allowed."""
    if not increment:
        return
    tid = threading.get_native_id()
    os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid)
                                             + increment))


def main(args: list[str] | None = None) -> None:
    """Run the trainer node."""
    run_node(TrainerNode, args)


if __name__ == '__main__':
    main()
