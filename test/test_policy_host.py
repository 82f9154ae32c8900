"""The model process: the same answers as the policy in this process, clear errors, and a
fresh child after a crash."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator

import numpy as np
import pytest
from policy_helpers import tiny_image_config, tiny_image_normalizer, tiny_model

from robopocket_ros.inference.timing import probe_observation
from robopocket_ros.policy import Checkpoint, DiffusionPolicy
from robopocket_ros.policy.errors import CheckpointError, ModelHostError
from robopocket_ros.policy.host import PolicyHost


@pytest.fixture(scope='module')
def checkpoint() -> Checkpoint:
    config = tiny_image_config()
    return Checkpoint(config, tiny_image_normalizer(), tiny_model(config).state_dict(), 'v1')


@pytest.fixture(scope='module')
def host() -> Iterator[PolicyHost]:
    h = PolicyHost(threads=1)
    try:
        yield h
    finally:
        h.close()


def test_a_hosted_policy_answers_as_the_policy_in_this_process(
        host: PolicyHost, checkpoint: Checkpoint) -> None:
    hosted = host.load(checkpoint.to_bytes(include_training=False), 'cpu', 'eager')
    local = DiffusionPolicy.from_checkpoint(checkpoint, 'cpu', 'eager')
    assert (hosted.version, hosted.config, hosted.backend) == ('v1', local.config, 'eager')
    obs = [probe_observation(local.config)] * 2
    np.testing.assert_allclose(hosted.predict(obs, seed=7), local.predict(obs, seed=7),
                               atol=1e-5)
    seeds = [[1, 2, 3], [4, 5, 6]]
    np.testing.assert_allclose(hosted.sample(obs, seeds), local.sample(obs, seeds), atol=1e-5)


def test_a_bad_checkpoint_is_refused_with_the_reason_and_the_host_keeps_serving(
        host: PolicyHost, checkpoint: Checkpoint) -> None:
    good = host.load(checkpoint.to_bytes(include_training=False), 'cpu', 'eager')
    with pytest.raises(CheckpointError):
        host.load(b'not a checkpoint', 'cpu', 'eager')
    with pytest.raises(Exception, match='seeds'):
        good.sample([probe_observation(good.config)], [[1], [2]])   # 2 seed rows, 1 obs
    assert good.predict([probe_observation(good.config)], seed=0).shape == (
        1, good.config.pred_horizon, good.config.action_dim)


def test_after_the_child_dies_the_call_fails_and_the_next_one_runs_in_a_new_child(
        checkpoint: Checkpoint) -> None:
    host = PolicyHost(threads=1)
    try:
        hosted = host.load(checkpoint.to_bytes(include_training=False), 'cpu', 'eager')
        obs = [probe_observation(hosted.config)]
        expected = hosted.predict(obs, seed=3)
        first = host.pid
        assert first is not None
        os.kill(first, signal.SIGKILL)
        with pytest.raises(ModelHostError, match='died'):
            hosted.predict(obs, seed=3)
        assert host.pid not in (None, first)
        np.testing.assert_allclose(hosted.predict(obs, seed=3), expected, atol=1e-5)
    finally:
        host.close()
