"""Model backends: OpenVINO equals eager, is built on the server's loader thread, and a
build failure keeps the old model serving; the inference node's ``backend`` parameter."""

from __future__ import annotations

import logging
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import pytest
import torch
from conftest import wait_until
from policy_helpers import (
    GoalDataset,
    goal_config,
    random_observations,
    tiny_image_config,
    tiny_image_normalizer,
    tiny_model,
)
from rclpy.context import Context
from rclpy.parameter import Parameter

from robopocket_ros.domain.observation import TimedFrame, encode_jpeg
from robopocket_ros.inference import InferenceServer, ModelEvent, QueryRequest, QueryResult
from robopocket_ros.nodes.inference import InferenceNode
from robopocket_ros.policy import (
    BackendError,
    Checkpoint,
    DiffusionModel,
    DiffusionPolicy,
    Normalizer,
    PolicyConfig,
    resolve_backend,
)

TOLERANCE = 1e-4


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


def _assert_backend_equals_eager(model: DiffusionModel, norm: Normalizer,
                                 seeds: tuple[int, ...] = (0, 1)) -> None:
    eager = DiffusionPolicy(model, norm, 'v', 'cpu')
    fast = DiffusionPolicy(model, norm, 'v', 'cpu', backend='openvino')
    assert (eager.backend, fast.backend) == ('eager', 'openvino')
    for batch in (1, 4):
        obs = random_observations(model.config, batch, 3)
        for seed in seeds:
            want, got = eager.predict(obs, seed=seed), fast.predict(obs, seed=seed)
            assert got.shape == (batch, 16, 10)
            np.testing.assert_allclose(got, want, rtol=0, atol=TOLERANCE)


def test_openvino_predicts_what_eager_predicts_for_an_image_policy() -> None:
    _assert_backend_equals_eager(tiny_model(tiny_image_config()), tiny_image_normalizer())


def test_openvino_predicts_what_eager_predicts_for_a_low_dim_policy() -> None:
    _assert_backend_equals_eager(tiny_model(goal_config()), GoalDataset(8).normalizer())


def test_openvino_predicts_what_eager_predicts_for_the_default_policy() -> None:
    cfg = PolicyConfig()
    norm = Normalizer.fit(-np.ones(10), np.ones(10), np.zeros(10), np.ones(10))
    _assert_backend_equals_eager(tiny_model(cfg), norm, seeds=(0,))


def test_auto_is_openvino_on_the_cpu_and_eager_on_cuda() -> None:
    assert resolve_backend('auto', torch.device('cpu')) == 'openvino'
    assert resolve_backend('auto', torch.device('cuda')) == 'eager'
    assert resolve_backend('eager', torch.device('cuda')) == 'eager'
    with pytest.raises(BackendError, match="'openvino' runs on the CPU"):
        resolve_backend('openvino', torch.device('cuda'))
    with pytest.raises(BackendError, match='not in'):
        resolve_backend('tensorrt', torch.device('cpu'))


def _checkpoint(version: str, seed: int = 0) -> bytes:
    cfg = tiny_image_config()
    return Checkpoint(cfg, tiny_image_normalizer(), tiny_model(cfg, seed).state_dict(),
                      version).to_bytes(include_training=False)


def _request(query: int) -> QueryRequest:
    rng = np.random.default_rng(query)
    frame = TimedFrame(stamp_ns=query, tcp_pose=np.eye(4), gripper_width=0.04,
                       jpeg=encode_jpeg(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)))
    return QueryRequest('a', query, 'start', frame)


def test_a_new_checkpoint_serves_eager_at_once_then_compiled_and_a_failed_build_stays_eager(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    builders: list[str] = []

    def profile(frame: FrameType, event: str, _arg: Any) -> None:
        if event == 'call' and frame.f_code.co_name == 'compile_openvino':
            builders.append(threading.current_thread().name)

    results: list[QueryResult] = []
    events: list[ModelEvent] = []
    threading.setprofile(profile)   # every thread started from here on
    try:
        server = InferenceServer(results.append, events.append, 'cpu', backend='openvino')
        server.start()
    finally:
        threading.setprofile(None)  # type: ignore[arg-type]
    try:
        server.load(_checkpoint('v1'), 'first')
        wait_until(lambda: server.version == 'v1', 60.0, 'v1 serving')
        wait_until(lambda: server.policy is not None and server.policy.backend == 'openvino',
                   60.0, 'v1 compiled by OpenVINO')
        assert builders == ['inference-loader']
        assert events == [ModelEvent('v1', None)]     # the upgrade is not a new model
        with monkeypatch.context() as patch, caplog.at_level(logging.WARNING):
            patch.setitem(sys.modules, 'openvino', None)   # openvino cannot be imported
            server.load(_checkpoint('v2', seed=1), 'second')
            wait_until(lambda: 'v2 stays on eager torch' in caplog.text, 60.0,
                       'the failed build of v2')
        server.submit(_request(7))
        wait_until(lambda: bool(results), 30.0, 'an answer from v2')
    finally:
        server.stop()
    assert events == [ModelEvent('v1', None), ModelEvent('v2', 'v1')]
    assert server.policy is not None and server.policy.backend == 'eager'
    assert results[0].model_version == 'v2' and results[0].trajectory is not None, \
        results[0].error


@pytest.mark.parametrize(('backend', 'built'), [(None, 'openvino'), ('eager', 'eager')])
def test_the_node_parameter_backend_selects_the_backend(
        ros_context: Context, tmp_path: Path, backend: str | None, built: str) -> None:
    path = tmp_path / 'v1.ckpt'
    path.write_bytes(_checkpoint('v1'))
    params = [Parameter('device', value='cpu'), Parameter('checkpoint', value=str(path))]
    if backend is not None:
        params.append(Parameter('backend', value=backend))
    node = InferenceNode(context=ros_context, parameter_overrides=params)
    try:
        wait_until(lambda: node.server.policy is not None and node.server.policy.backend == built,
                   60.0, f'the checkpoint served on {built}')
    finally:
        node.destroy_node()


def test_overflowing_weights_are_rejected_by_the_probe_not_by_the_backend_check() -> None:
    cfg = tiny_image_config()
    state = {k: v * 1e30 if v.is_floating_point() else v
             for k, v in tiny_model(cfg, 1).state_dict().items()}
    events: list[ModelEvent] = []
    server = InferenceServer(lambda r: None, events.append, 'cpu', backend='openvino')
    server.start()
    try:
        server.load(Checkpoint(cfg, tiny_image_normalizer(), state, 'v1').to_bytes(), 'huge')
        wait_until(lambda: bool(events), 60.0, 'the rejection')
    finally:
        server.stop()
    assert events[0].rejected is not None
    assert 'prediction from a zero observation is not finite' in events[0].rejected
