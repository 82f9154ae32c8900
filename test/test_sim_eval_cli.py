"""``robopocket eval``: a checkpoint scored in simulated episodes, as ``sim.evaluate`` does."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from robopocket_ros.cli import main
from robopocket_ros.domain.observation import Observation
from robopocket_ros.policy import (
    Checkpoint,
    DiffusionModel,
    DiffusionPolicy,
    Normalizer,
    PolicyConfig,
)
from robopocket_ros.sim import (
    SIM_STATE_DIM,
    SIM_STATE_SPEC,
    ExpertPolicy,
    SimConfig,
    evaluate,
    expert_demo,
    observe,
)


@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained low-dim sim policy whose normaliser is fitted on expert data."""
    cfg = PolicyConfig(observation=SIM_STATE_SPEC, extras_dims={'sim_state': SIM_STATE_DIM},
                       down_dims=(32, 64), step_embed_dim=32)
    reference = SimConfig().robot_base_pose()
    obs = [observe(s, SIM_STATE_SPEC, reference) for s in expert_demo(0).states]
    actions = ExpertPolicy(SIM_STATE_SPEC)(obs)
    normalizer = Normalizer.from_arrays(actions, np.stack([o.low_dim for o in obs]))
    torch.manual_seed(0)
    model = DiffusionModel(cfg, load_pretrained=False)
    path = tmp_path_factory.mktemp('ckpt') / 'policy.ckpt'
    Checkpoint(cfg, normalizer, model.state_dict(), 'untrained-1').save(path)
    return path


def test_eval_prints_the_scores_that_evaluate_gives(checkpoint: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(['eval', '--checkpoint', str(checkpoint), '--episodes', '3', '--seed', '50',
              '--max-steps', '24', '--device', 'cpu'])
    assert exit_info.value.code == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    policy = DiffusionPolicy.from_checkpoint(Checkpoint.load(checkpoint), 'cpu')
    calls = 0

    def predict(observations: list[Observation]) -> np.ndarray:
        nonlocal calls
        calls += 1
        return policy.predict(observations, seed=50 + calls)

    expected = evaluate(predict, SIM_STATE_SPEC, range(50, 53), max_steps=24)
    assert report['episodes'] == 3 and report['first_seed'] == 50
    assert report['model_version'] == 'untrained-1'
    assert report['points'] == [s.points for s in expected.scores]
    assert report['queries'] == expected.queries == 3


def test_eval_of_a_missing_checkpoint_fails_with_its_path(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    missing = tmp_path / 'nope.ckpt'
    with pytest.raises(SystemExit) as exit_info:
        main(['eval', '--checkpoint', str(missing)])
    assert exit_info.value.code == 2
    assert str(missing) in capsys.readouterr().err
