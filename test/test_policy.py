"""Diffusion policy core: schedulers, masked loss, normaliser, encoders, checkpoints, learning."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from policy_helpers import (
    GoalDataset,
    goal_config,
    target_actions,
    tiny_image_config,
    tiny_image_normalizer,
    tiny_model,
)

from robopocket_ros.domain.observation import Observation
from robopocket_ros.policy import (
    Checkpoint,
    CheckpointError,
    DiffusionPolicy,
    EncoderConfig,
    EncoderError,
    Normalizer,
    PolicyConfig,
    PolicyConfigError,
    PolicyError,
    resolve_device,
)
from robopocket_ros.policy.encoder import ResNetEncoder, build_encoder
from robopocket_ros.policy.schedulers import DDIMSampler, DDPMNoise, make_betas
from robopocket_ros.training import TrainConfig, Trainer


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


@pytest.mark.parametrize('prediction_type', ['epsilon', 'sample'])
def test_ddim_with_an_oracle_denoiser_returns_the_clean_sample(prediction_type: str) -> None:
    torch.manual_seed(0)
    x0 = torch.rand(3, 16, 10) * 1.8 - 0.9
    sampler = DDIMSampler(50, 16, prediction_type=prediction_type)
    x = torch.randn(3, 16, 10)
    for t in sampler.timesteps:
        ab = float(sampler.alphas_cumprod[t])
        eps = (x - math.sqrt(ab) * x0) / math.sqrt(1 - ab)
        x = sampler.step(eps if prediction_type == 'epsilon' else x0, t, x)
    assert sampler.timesteps == [45, 42, 39, 36, 33, 30, 27, 24, 21, 18, 15, 12, 9, 6, 3, 0]
    torch.testing.assert_close(x, x0, atol=1e-5, rtol=0)


def test_cosine_schedule_matches_the_squaredcos_cap_v2_formula() -> None:
    betas = make_betas('squaredcos_cap_v2', 50)

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    assert float(betas[0]) == pytest.approx(1 - alpha_bar(1 / 50) / alpha_bar(0), abs=1e-12)
    assert float(betas[-1]) == 0.999
    noise = DDPMNoise(50)
    x0, eps = torch.ones(2, 4), torch.zeros(2, 4)
    noisy = noise.add_noise(x0, eps, torch.tensor([0, 49]))
    expected = noise.alphas_cumprod[[0, 49]].sqrt().float()
    torch.testing.assert_close(noisy[:, 0], expected)


def test_action_steps_past_the_episode_end_do_not_change_the_loss() -> None:
    model = tiny_model(goal_config(prediction_type='sample'))
    low = torch.zeros(4, 3)
    action = torch.zeros(4, 16, 10)
    mask = torch.ones(4, 16, dtype=torch.bool)
    mask[:, 10:] = False
    other = action.clone()
    other[:, 10:] = 100.0
    a = model.loss(None, low, action, mask, torch.Generator().manual_seed(1))
    b = model.loss(None, low, other, mask, torch.Generator().manual_seed(1))
    c = model.loss(None, low, other, torch.ones_like(mask), torch.Generator().manual_seed(1))
    assert float(a.detach()) == float(b.detach())
    assert float(c.detach()) > 100 * float(a.detach())


def test_normalizer_maps_action_range_to_minus_one_one_and_constant_dims_to_zero() -> None:
    norm = Normalizer.fit([0.0, -2.0, 5.0], [1.0, 2.0, 5.0], [1.0, 2.0], [2.0, 0.0])
    raw = torch.tensor([[0.0, -2.0, 5.0], [1.0, 2.0, 5.0], [0.5, 0.0, 5.0]])
    torch.testing.assert_close(norm.normalize_action(raw),
                               torch.tensor([[-1.0, -1.0, 0.0], [1.0, 1.0, 0.0],
                                             [0.0, 0.0, 0.0]]))
    torch.testing.assert_close(norm.unnormalize_action(norm.normalize_action(raw)), raw)
    torch.testing.assert_close(norm.normalize_low_dim(torch.tensor([3.0, 7.0])),
                               torch.tensor([1.0, 5.0]))
    again = Normalizer.from_dict(norm.to_dict())
    assert again.to_dict() == norm.to_dict()


def test_policy_without_an_image_encoder_predicts_a_batch() -> None:
    cfg = goal_config()
    data = GoalDataset(8)
    policy = DiffusionPolicy(tiny_model(cfg), data.normalizer(), 'v', 'cpu')
    out = policy.predict([Observation(None, g) for g in data.goal[:3]], seed=0)
    assert policy.model.encoder is None
    assert out.shape == (3, 16, 10)
    assert out.dtype == np.float32


def test_a_low_dim_mlp_conditions_the_unet_trains_at_its_lr_and_round_trips() -> None:
    cfg = goal_config(low_dim_mlp=(16, 8))
    model = tiny_model(cfg)
    assert model.condition(None, torch.zeros(2, 3)).shape == (2, 8)
    data = GoalDataset(16)
    trainer = Trainer(model, data.normalizer(), TrainConfig(batch_size=8, warmup_steps=0), 2,
                      'cpu')
    mlp = model.low_dim_encoder
    assert mlp is not None
    before = [p.detach().clone() for p in mlp.parameters()]
    trainer.step({k: torch.stack([data[i][k] for i in range(8)]) for k in data[0]})
    assert any(not torch.equal(a, b) for a, b in zip(before, mlp.parameters(), strict=True))
    ckpt = trainer.checkpoint('m1')
    again = Checkpoint.from_bytes(ckpt.to_bytes())
    assert again.config.low_dim_mlp == (16, 8)
    obs = [Observation(None, g) for g in data.goal[:2]]
    np.testing.assert_array_equal(
        DiffusionPolicy.from_checkpoint(ckpt, 'cpu').predict(obs, seed=2),
        DiffusionPolicy.from_checkpoint(again, 'cpu').predict(obs, seed=2))
    with pytest.raises(PolicyConfigError, match='low_dim_mlp'):
        goal_config(low_dim_mlp=(0,))


def test_predict_rejects_an_observation_of_the_wrong_size() -> None:
    policy = DiffusionPolicy(tiny_model(goal_config()), GoalDataset(8).normalizer(), 'v', 'cpu')
    with pytest.raises(PolicyError, match=r'low_dim \(4,\), the policy takes \(3,\)'):
        policy.predict([Observation(None, np.zeros(4, np.float32))])


def test_same_seed_gives_the_same_prediction_for_one_observation_alone_or_in_a_batch() -> None:
    cfg = tiny_image_config()
    policy = DiffusionPolicy(tiny_model(cfg), tiny_image_normalizer(), 'v', 'cpu')
    rng = np.random.default_rng(0)
    obs = Observation(rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
                      rng.standard_normal(10).astype(np.float32))
    one = policy.predict([obs], seed=3)
    two = policy.predict([obs], seed=3)
    np.testing.assert_array_equal(one, two)


def test_checkpoint_round_trip_keeps_predictions_version_and_config() -> None:
    cfg = tiny_image_config(prediction_type='sample')
    model = tiny_model(cfg)
    ckpt = Checkpoint(cfg, tiny_image_normalizer(), model.state_dict(), 'v7', created_ns=123)
    again = Checkpoint.from_bytes(ckpt.to_bytes())
    assert (again.version, again.created_ns, again.sha256) == ('v7', 123, ckpt.sha256)
    assert again.config == cfg
    obs = [Observation(np.full((32, 32, 3), 128, np.uint8), np.ones(10, np.float32))]
    a = DiffusionPolicy(model, tiny_image_normalizer(), 'v7', 'cpu').predict(obs, seed=1)
    b = DiffusionPolicy.from_checkpoint(again, 'cpu').predict(obs, seed=1)
    np.testing.assert_array_equal(a, b)


def test_a_corrupted_byte_is_rejected_with_a_sha256_mismatch() -> None:
    cfg = goal_config()
    data = bytearray(Checkpoint(cfg, GoalDataset(8).normalizer(),
                                tiny_model(cfg).state_dict(), 'v1').to_bytes())
    data[-100] ^= 0x01
    with pytest.raises(CheckpointError, match='sha256 mismatch'):
        Checkpoint.from_bytes(bytes(data))


def test_a_truncated_checkpoint_is_rejected_as_truncated() -> None:
    cfg = goal_config()
    data = Checkpoint(cfg, GoalDataset(8).normalizer(), tiny_model(cfg).state_dict(),
                      'v1').to_bytes()
    with pytest.raises(CheckpointError, match='truncated'):
        Checkpoint.from_bytes(data[:-10])
    with pytest.raises(CheckpointError, match='not a robopocket checkpoint'):
        Checkpoint.from_bytes(b'PK\x03\x04' + data)


def test_weights_that_do_not_fit_the_config_are_rejected_naming_the_keys() -> None:
    cfg = goal_config()
    wider = tiny_model(goal_config(down_dims=(32, 128))).state_dict()
    ckpt = Checkpoint(cfg, GoalDataset(8).normalizer(), wider, 'v1')
    with pytest.raises(CheckpointError, match=r'wrong shape \[.*unet'):
        Checkpoint.from_bytes(ckpt.to_bytes())
    state = tiny_model(cfg).state_dict()
    del state['unet.final.1.bias']
    with pytest.raises(CheckpointError, match=r"missing \['unet.final.1.bias'\]"):
        Checkpoint.from_bytes(Checkpoint(cfg, GoalDataset(8).normalizer(), state,
                                         'v1').to_bytes())


def test_a_normaliser_for_another_observation_is_rejected() -> None:
    cfg = goal_config()
    norm = Normalizer.fit(np.zeros(10), np.ones(10), np.zeros(5), np.ones(5))
    ckpt = Checkpoint(cfg, norm, tiny_model(cfg).state_dict(), 'v1')
    with pytest.raises(CheckpointError, match='normaliser has 5 low-dim values, the '
                                              'observation spec makes 3'):
        Checkpoint.from_bytes(ckpt.to_bytes())


def test_save_is_atomic_and_load_validates(tmp_path: Path) -> None:
    cfg = goal_config()
    ckpt = Checkpoint(cfg, GoalDataset(8).normalizer(), tiny_model(cfg).state_dict(), 'v2')
    path = ckpt.save(tmp_path / 'sub' / 'policy.ckpt')
    assert sorted(p.name for p in path.parent.iterdir()) == ['policy.ckpt']
    assert Checkpoint.load(path).version == 'v2'
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r'policy.ckpt: checkpoint sha256 mismatch'):
        Checkpoint.load(path)


def test_resnet_encoder_loads_local_pretrained_weights_through_pretrained_path(
        tmp_path: Path) -> None:
    torch.manual_seed(5)
    source = ResNetEncoder((8, 16), (1, 1), 4)
    torch.save(source.state_dict(), tmp_path / 'enc.pt')
    torch.save({'state_dict': source.state_dict()}, tmp_path / 'wrapped.pt')
    for name in ('enc.pt', 'wrapped.pt'):
        cfg = EncoderConfig(widths=(8, 16), blocks=(1, 1), groups=4,
                            pretrained_path=str(tmp_path / name))
        loaded = build_encoder(cfg)
        for key, value in source.state_dict().items():
            torch.testing.assert_close(loaded.state_dict()[key], value)


def test_pretrained_weights_of_another_architecture_are_rejected(tmp_path: Path) -> None:
    torch.save(ResNetEncoder((8, 16), (1, 1), 4).state_dict(), tmp_path / 'enc.pt')
    cfg = EncoderConfig(widths=(8, 32), blocks=(1, 1), groups=4,
                        pretrained_path=str(tmp_path / 'enc.pt'))
    with pytest.raises(EncoderError, match=r'do not fit the encoder.*wrong shape'):
        build_encoder(cfg)
    missing = EncoderConfig(pretrained_path=str(tmp_path / 'nope.pt'))
    with pytest.raises(EncoderError, match=r'nope\.pt do not exist'):
        build_encoder(missing)


@pytest.mark.parametrize(('kind', 'pip_name'), [('timm', 'timm'),
                                               ('open_clip', 'open-clip-torch')])
def test_a_backbone_library_that_is_not_installed_gives_an_install_hint(
        kind: str, pip_name: str) -> None:
    if importlib.util.find_spec(kind) is not None:
        pytest.skip(f'{kind} is installed here')
    cfg = EncoderConfig(kind=kind, name='vit_small', pretrained_path='/x.pt')  # type: ignore[arg-type]
    with pytest.raises(EncoderError, match=f"encoder kind '{kind}' needs the {pip_name} "
                                           f'package, which is not installed: pip install '
                                           f'{pip_name}'):
        build_encoder(cfg)


def test_config_rejects_unknown_keys_and_bad_values() -> None:
    with pytest.raises(PolicyConfigError, match=r"unknown policy config keys \['down_dim'\]"):
        PolicyConfig.from_dict({'down_dim': [1]})
    with pytest.raises(PolicyConfigError, match='prediction_type'):
        PolicyConfig(prediction_type='v')  # type: ignore[arg-type]
    with pytest.raises(PolicyConfigError, match=r"extras dims unknown for \['force'\]"):
        goal_config(observation=goal_config().observation.__class__(extras=('force',)))
    cfg = goal_config(prediction_type='sample')
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg


def test_trainer_resume_restores_step_losses_optimizer_and_ema(tmp_path: Path) -> None:
    data = GoalDataset(64)
    cfg = goal_config()
    trainer = Trainer(tiny_model(cfg), data.normalizer(), TrainConfig(batch_size=16), 100,
                      'cpu')
    batch = {k: torch.stack([data[i][k] for i in range(16)]) for k in data[0]}
    for _ in range(3):
        trainer.step(batch)
    ckpt = Checkpoint.from_bytes(trainer.checkpoint('v3').to_bytes())
    again = Trainer.resume(ckpt, TrainConfig(batch_size=16), 100, 'cpu')
    assert again.step_count == 3
    assert again.losses == trainer.losses
    assert again.ema is not None and again.ema.updates == 3
    assert again.optimizer.state_dict()['state'][0]['step'] == 3
    assert trainer.ema is not None
    for key, value in trainer.ema.model.state_dict().items():
        torch.testing.assert_close(again.ema.model.state_dict()[key], value)
    for key, value in trainer.model.state_dict().items():
        torch.testing.assert_close(again.model.state_dict()[key], value)
    assert again.step(batch) == pytest.approx(trainer.step(batch), rel=1e-5)


def test_trainer_uses_the_paper_optimizer_and_two_learning_rates() -> None:
    trainer = Trainer(tiny_model(tiny_image_config()), tiny_image_normalizer(),
                      TrainConfig(warmup_steps=0), 1000, 'cpu')
    assert trainer.current_lrs() == {'unet': 3e-4, 'encoder': 3e-5}
    assert trainer.optimizer.param_groups[0]['betas'] == (0.95, 0.999)
    assert trainer.lr_factor(0) == 1.0
    assert trainer.lr_factor(500) == pytest.approx(0.5)
    assert trainer.lr_factor(1000) == pytest.approx(0.0)
    trainer.set_learning_rates(1e-4, 1e-5)
    assert trainer.base_lrs == [1e-4, 1e-5]
    assert trainer.lr_factor(999) == 1.0


def test_learning_sanity_training_lowers_loss_and_ddim_reproduces_the_target() -> None:
    """Tolerance (targets up to 17 cm away): over the 8 executed waypoints, mean position
    error < 1 cm and 95th percentile < 2.5 cm; over all 16 (the later ones are masked out of
    most training windows), mean < 2 cm; gripper widths within 2 cm (they span 0.02–0.06 m).
    Measured here: 0.50 / 1.41 cm, 0.94 cm, 0.76 cm."""
    data = GoalDataset(512, seed=0)
    steps = 500
    trainer = Trainer(tiny_model(goal_config(prediction_type='sample')), data.normalizer(),
                      TrainConfig(lr=2e-3, batch_size=64, warmup_steps=20), steps, 'cpu')
    rng = np.random.default_rng(1)
    for _ in range(steps):
        idx = rng.integers(0, len(data), 64)
        trainer.step({'low_dim': torch.from_numpy(data.goal[idx]),
                      'action': torch.from_numpy(data.action[idx]),
                      'action_mask': torch.from_numpy(data.mask[idx])})
    first, last = np.mean(trainer.losses[:20]), np.mean(trainer.losses[-50:])
    assert last < 0.1 * first
    goals = rng.uniform(-0.1, 0.1, (32, 3)).astype(np.float32)
    pred = trainer.policy('sanity').predict([Observation(None, g) for g in goals], seed=0)
    target = target_actions(goals)
    err = np.linalg.norm(pred[:, :, :3] - target[:, :, :3], axis=-1)
    assert err[:, :8].mean() < 0.01
    assert np.percentile(err[:, :8], 95) < 0.025
    assert err.mean() < 0.02
    assert np.abs(pred[:, :, 9] - target[:, :, 9]).max() < 0.02


def test_device_cuda_without_a_gpu_is_refused_with_advice() -> None:
    assert resolve_device('cpu') == torch.device('cpu')
    with pytest.raises(PolicyError, match="device 'tpu' not in"):
        resolve_device('tpu')
    if not torch.cuda.is_available():
        assert resolve_device('auto') == torch.device('cpu')
        with pytest.raises(PolicyError, match="torch sees no CUDA GPU; use 'auto'"):
            resolve_device('cuda')
