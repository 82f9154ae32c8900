"""Inference first: the trainer pauses between steps while an inference node is busy."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from conftest import spinning, wait_until
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String
from test_inference_node import FakePhoneTopics, _checkpoint, _stream_until, inference_node
from test_online_training import _record, base_checkpoint, data_root  # noqa: F401

from robopocket_ros.dataset import DataRoot
from robopocket_ros.msg_adapters.events import json_from_msg
from robopocket_ros.nodes.kit.qos import EVENTS
from robopocket_ros.nodes.trainer import TrainerNode
from robopocket_ros.training.online import OnlineConfig, OnlineFinetuner
from robopocket_ros.training.yielding import InferenceGate
from robopocket_ros.wire import topics


@pytest.fixture
def corrected(data_root: DataRoot) -> DataRoot:  # noqa: F811
    _record(data_root, 'fix_1', 'correction', 30, 20)
    return data_root


@contextmanager
def _running(root: DataRoot, base: Path, gate: InferenceGate, **config: object
             ) -> Iterator[OnlineFinetuner]:
    settings = {'batch_size': 8, 'sync_every': 1000, 'rescan_s': 30.0,
                'yield_to_inference': True, **config}
    finetuner = OnlineFinetuner(root.root, base, root.root / 'trainer',
                                OnlineConfig(**settings), lambda _: None,  # type: ignore[arg-type]
                                gate)
    stop = threading.Event()
    thread = threading.Thread(target=finetuner.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield finetuner
    finally:
        stop.set()
        finetuner.wake()
        gate.report('/inference', 0)
        thread.join(30)


@pytest.fixture
def gate() -> InferenceGate:
    return InferenceGate()


def test_training_waits_while_inference_is_busy_and_resumes_when_it_is_idle(
        corrected: DataRoot, base_checkpoint: Path, gate: InferenceGate) -> None:  # noqa: F811
    gate.report('/inference', 2)
    with _running(corrected, base_checkpoint, gate, yield_max_s=60.0) as finetuner:
        wait_until(lambda: finetuner.status.state == 'yielding', 30, 'a pause')
        assert finetuner.status.step == 0 and finetuner.status.yields == 1
        gate.report('/other_inference', 0)          # another node's idle does not count
        assert gate.busy
        gate.report('/inference', 0)
        wait_until(lambda: finetuner.status.step >= 3, 60, 'training after the pause')
        assert finetuner.status.yields == 1 and finetuner.status.yielded_s > 0


def test_a_pause_lasts_at_most_yield_max_s_so_training_never_starves(
        corrected: DataRoot, base_checkpoint: Path, gate: InferenceGate) -> None:  # noqa: F811
    gate.report('/inference', 1)                    # busy for good
    with _running(corrected, base_checkpoint, gate, yield_max_s=0.02) as finetuner:
        wait_until(lambda: finetuner.status.step >= 3, 60, 'steps between pauses')
        assert finetuner.status.yields >= 3


def test_with_yield_to_inference_off_training_ignores_a_busy_inference(
        corrected: DataRoot, base_checkpoint: Path, gate: InferenceGate) -> None:  # noqa: F811
    gate.report('/inference', 1)
    with _running(corrected, base_checkpoint, gate, yield_max_s=60.0,
                              yield_to_inference=False) as finetuner:
        wait_until(lambda: finetuner.status.step >= 3, 60, 'training')
        assert finetuner.status.yields == 0


def test_a_node_silent_while_busy_is_forgotten() -> None:
    gate = InferenceGate(forget_s=0.05)
    gate.report('/inference', 1)
    wait_until(lambda: not gate.busy, 10, 'the silent node forgotten')
    assert gate.wait_idle(60.0) == 0.0


def test_trainer_node_yields_to_an_inference_node_serving_a_phone(
        ros_context: Context, executor: SingleThreadedExecutor, corrected: DataRoot,
        base_checkpoint: Path, tmp_path: Path) -> None:  # noqa: F811
    """Real DDS: the inference node answers a phone's frames (a query per execution horizon)
    and says so on /inference/busy; the trainer node hears it and pauses its steps."""
    ckpt = tmp_path / 'v1.ckpt'
    ckpt.write_bytes(_checkpoint('v1'))
    probe = Node('busy_probe', context=ros_context)
    executor.add_node(probe)
    reports: list[dict[str, object]] = []
    probe.create_subscription(String, topics.INFERENCE_BUSY,
                              lambda m: reports.append(json_from_msg(m)), EVENTS)
    trainer = TrainerNode(context=ros_context, parameter_overrides=[
        Parameter('data_root', value=str(corrected.root)),
        Parameter('base_checkpoint', value=str(base_checkpoint)),
        Parameter('online.batch_size', value=8), Parameter('online.rescan_s', value=60.0),
        Parameter('online.yield_max_s', value=5.0),
        Parameter('online.yield_to_inference', value=True)])
    with spinning(executor, trainer), inference_node(ros_context, executor,
                                                     checkpoint=str(ckpt)):
        fake = FakePhoneTopics(ros_context, executor)
        _stream_until(fake, lambda: trainer.finetuner is not None
                      and trainer.finetuner.status.yields > 0
                      and {'node': '/inference', 'queries': 0} in reports,
                      'the trainer to yield and the node to say it is idle again',
                      timeout=60.0)
        assert any(int(r['queries']) >= 1 for r in reports)  # type: ignore[call-overload]
        # the parameter is live: off, the trainer no longer pauses
        assert trainer.set_parameters([Parameter('online.yield_to_inference',
                                                 value=False)])[0].successful
        finetuner = trainer.finetuner
        yields, step = finetuner.status.yields, finetuner.status.step
        _stream_until(fake, lambda: finetuner.status.step >= step + 5, 'steps without pauses',
                      timeout=60.0)
        assert finetuner.status.yields <= yields + 1
