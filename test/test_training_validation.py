"""Held-out validation during training, the convergence stop, and where blocks ended."""

from __future__ import annotations

import pytest

from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.reading.samples import SampleDataset
from robopocket_ros.demo.phases import synthesise_demos
from robopocket_ros.demo.plan import DemoPlan
from robopocket_ros.policy import Checkpoint
from robopocket_ros.policy.normalizer import Normalizer
from robopocket_ros.sim import GRIP_THRESHOLD
from robopocket_ros.sim.scoring import EpisodeScore, block_stages
from robopocket_ros.training import train
from robopocket_ros.training.errors import TrainingError
from robopocket_ros.training.offline import stalled
from robopocket_ros.training.trainer import TrainConfig, Trainer
from robopocket_ros.training.validation import HeldOut, action_error, flattened_at, validation_loss


def _data(tmp_path, name: str, seeds: range) -> SampleDataset:
    plan = DemoPlan.quick(obs='object_map')
    synthesise_demos(tmp_path / name, seeds, plan, name)
    config = plan.policy_config()
    return SampleDataset(DataRoot(tmp_path / name).episodes(), config.observation,
                         config.pred_horizon, config.action_dt)


def test_training_stops_once_the_held_out_loss_stops_falling_and_keeps_its_curve(tmp_path):
    plan = DemoPlan.quick(obs='object_map')
    data = _data(tmp_path, 'train', range(2_000_000, 2_000_003))
    held = HeldOut.of(_data(tmp_path, 'val', range(3_000_000, 3_000_002)), max_samples=64,
                      batch_size=32)
    assert held.samples == 64 and len(held.batches) == 2
    config = plan.train_config().with_(steps=400, batch_size=16, validate_every=10, patience=2,
                                       min_improvement=0.5)
    out = tmp_path / 'p.ckpt'
    result = train(data, Normalizer.from_stats(data.stats()), plan.policy_config(), config,
                   out, progress=False, held_out=held)
    # a 50 % gain every 10 steps cannot last: the stop comes long before step 400
    assert result.converged and result.steps < 400
    assert [s for s, _ in result.validation] == list(range(10, result.steps + 1, 10))
    assert stalled(result.validation, 2, 0.5)
    ckpt = Checkpoint.load(out)
    assert ckpt.training is not None
    trainer = Trainer.resume(ckpt, config, 400, 'cpu')
    assert trainer.validation == list(result.validation)
    # the same weights and held-out set give the same loss: fixed noise and timesteps
    assert validation_loss(trainer, held) == validation_loss(trainer, held)
    error = action_error(trainer, held, GRIP_THRESHOLD)
    assert error.position_m > 0 and 0.0 <= error.grip_agreement <= 1.0
    assert flattened_at(result.validation, tolerance=10.0) == 10


def test_the_stall_rule_and_its_config_checks():
    falling = [(i, 1.0 / i) for i in range(1, 8)]
    assert not stalled(falling, 3, 0.01)
    flat = [(1, 1.0), (2, 0.5), (3, 0.499), (4, 0.498), (5, 0.51)]
    assert stalled(flat, 3, 0.01) and not stalled(flat, 4, 0.01) and not stalled(flat, 0, 0.01)
    with pytest.raises(TrainingError, match='patience needs validate_every'):
        TrainConfig(patience=2)
    with pytest.raises(TrainingError, match='no validation points'):
        flattened_at([])


def test_each_block_ends_in_one_stage():
    score = EpisodeScore(points=3, block_points=(3, 2, 3), sorted_order=(2, 0),
                         steps=400, final_box=(0, 2, 2))
    assert block_stages(score) == ['out_of_order', 'wrong_box', 'sorted']
    score = EpisodeScore(points=3, block_points=(3, 1, 2), sorted_order=(0,), steps=400,
                         final_box=(0, -1, -1))
    assert block_stages(score) == ['sorted', 'not_grasped', 'not_placed']
    assert block_stages(EpisodeScore(0, (0, 0, 0), (), 400, (-1, -1, -1))) == [
        'not_reached'] * 3
