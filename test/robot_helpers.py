"""A small low-dim sim policy trained in seconds on expert demos (for the robot tests)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from robopocket_ros.domain.actions import encode_actions
from robopocket_ros.domain.observation import ObservationSpec
from robopocket_ros.policy import Checkpoint, DiffusionModel, Normalizer, PolicyConfig
from robopocket_ros.policy.config import EncoderConfig
from robopocket_ros.sim import (
    PERCEIVED_STATE_DIM,
    SIM_STATE_DIM,
    SIM_STATE_SPEC,
    SimConfig,
    expert_demo,
    observe,
)
from robopocket_ros.training.offline import train
from robopocket_ros.training.trainer import TrainConfig

HORIZON = 16


class DemoSamples(Dataset[dict[str, torch.Tensor]]):
    """Every state of some expert demos with the 16 steps that followed it (masked past the
    end of the demo)."""

    def __init__(self, seeds: range, spec: ObservationSpec = SIM_STATE_SPEC) -> None:
        reference = SimConfig().robot_base_pose()
        low, act, mask = [], [], []
        for seed in seeds:
            states = expert_demo(seed).states
            for k, state in enumerate(states[:-1]):
                future = list(states[k + 1:k + 1 + HORIZON])
                valid = len(future)
                future += [future[-1]] * (HORIZON - valid)
                low.append(observe(state, spec, reference, seed=seed).low_dim)
                act.append(encode_actions(state.tcp, np.stack([s.tcp for s in future]),
                                          np.array([s.width for s in future])))
                mask.append(np.arange(HORIZON) < valid)
        self.low_dim = np.stack(low)
        self.action = np.stack(act)
        self.mask = np.stack(mask)

    def __len__(self) -> int:
        return int(self.low_dim.shape[0])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {'low_dim': torch.from_numpy(self.low_dim[i]),
                'action': torch.from_numpy(self.action[i]),
                'action_mask': torch.from_numpy(self.mask[i])}


def trained_sim_checkpoint(out: Path, demos: int = 20, steps: int = 300,
                           spec: ObservationSpec = SIM_STATE_SPEC) -> Path:
    """Train a tiny clean-sample low-dim policy observing ``spec`` (state, a simulated extras
    stream) on ``demos`` expert demos into ``out``."""
    torch.manual_seed(0)
    data = DemoSamples(range(demos), spec)
    normalizer = Normalizer.from_arrays(data.action[data.mask], data.low_dim)
    dims = {'sim_state': SIM_STATE_DIM, 'perceived_state': PERCEIVED_STATE_DIM}
    config = PolicyConfig(observation=spec,
                          extras_dims={name: dims[name] for name in spec.extras},
                          down_dims=(32, 64), step_embed_dim=32, prediction_type='sample')
    train(data, normalizer, config,
          TrainConfig(steps=steps, batch_size=64, lr=1e-3, warmup_steps=20, ema=True,
                      checkpoint_every=0),
          out, device='cpu', progress=False, version_prefix='robot-test')
    return out


def constant_checkpoint(out: Path, step: tuple[float, float, float] = (0.0, 0.0, -0.01),
                        width: float = 0.085, version: str = 'constant-1',
                        image_size: int | None = None, full_size: bool = False) -> Path:
    """A policy that always predicts the same chunk: every step the TCP ``step`` (m, TCP
    frame) from where it was queried, no rotation, the gripper at ``width``. Its U-Net's
    last layer is zero and its action range a single value, so the sample is exact. With
    ``image_size`` it also observes the camera (and so needs fresh images); ``full_size``
    keeps the default encoder and U-Net sizes (what a forward pass costs, for benches)."""
    action = np.array([*step, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, width])
    spec = replace(SIM_STATE_SPEC, image_size=image_size)
    config = PolicyConfig(observation=spec, extras_dims={'sim_state': SIM_STATE_DIM},
                          prediction_type='sample')
    if not full_size:
        config = config.with_(encoder=EncoderConfig(widths=(8, 16), blocks=(1, 1), groups=4),
                              down_dims=(16, 32), step_embed_dim=16, n_groups=4)
    torch.manual_seed(0)
    model = DiffusionModel(config, load_pretrained=False)
    last = model.unet.final[-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    dim = SIM_STATE_DIM + 10
    normalizer = Normalizer.fit(action, action, np.zeros(dim), np.ones(dim))
    Checkpoint(config, normalizer, model.state_dict(), version).save(out)
    return out
