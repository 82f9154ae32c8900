"""DDPM noising for training and DDIM sampling for inference (written here, not diffusers).

Both follow the diffusers implementations that Diffusion Policy / UMI use
(``DDPMScheduler`` for training, ``DDIMScheduler`` with ``set_alpha_to_one=True``,
``steps_offset=0``, ``clip_sample=True``, eta 0), in about a hundred lines; diffusers itself
is a large dependency for two small schedulers (docs/policy.md).
"""

from __future__ import annotations

import math

import torch

from robopocket_ros.policy.config import PREDICTION_TYPES
from robopocket_ros.policy.errors import PolicyConfigError


def make_betas(schedule: str, steps: int) -> torch.Tensor:
    """The β schedule: ``squaredcos_cap_v2`` (cosine, Nichol & Dhariwal) or ``linear``."""
    if steps < 1:
        raise PolicyConfigError(f'diffusion steps must be positive, got {steps}')
    if schedule == 'squaredcos_cap_v2':
        def alpha_bar(t: float) -> float:
            return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

        betas = [min(1 - alpha_bar((i + 1) / steps) / alpha_bar(i / steps), 0.999)
                 for i in range(steps)]
        return torch.tensor(betas, dtype=torch.float64)
    if schedule == 'linear':
        return torch.linspace(1e-4, 2e-2, steps, dtype=torch.float64)
    raise PolicyConfigError(f'unknown beta schedule {schedule!r}')


class DDPMNoise:
    """Forward process q(x_t | x_0) for training with ``steps`` timesteps."""

    def __init__(self, steps: int, schedule: str = 'squaredcos_cap_v2') -> None:
        self.steps = steps
        betas = make_betas(schedule, steps)
        self.alphas_cumprod = torch.cumprod(1.0 - betas, dim=0)

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor,
                  timesteps: torch.Tensor) -> torch.Tensor:
        """``sqrt(ᾱ_t)·x0 + sqrt(1-ᾱ_t)·noise`` per batch element."""
        ab = self.alphas_cumprod.to(x0.device)[timesteps].to(x0.dtype)
        shape = (-1,) + (1,) * (x0.dim() - 1)
        return ab.sqrt().view(shape) * x0 + (1 - ab).sqrt().view(shape) * noise

    def sample_timesteps(self, batch: int, device: torch.device,
                         generator: torch.Generator | None = None) -> torch.Tensor:
        """Uniform random training timesteps."""
        return torch.randint(0, self.steps, (batch,), device=device, generator=generator)


class DDIMSampler:
    """Deterministic DDIM (eta 0) over ``inference_steps`` of a ``train_steps`` process."""

    def __init__(self, train_steps: int, inference_steps: int,
                 schedule: str = 'squaredcos_cap_v2', prediction_type: str = 'epsilon',
                 clip_sample: bool = True) -> None:
        if not 1 <= inference_steps <= train_steps:
            raise PolicyConfigError(
                f'inference_steps {inference_steps} must be in 1..{train_steps}')
        if prediction_type not in PREDICTION_TYPES:
            raise PolicyConfigError(
                f'prediction_type {prediction_type!r} is not one of {PREDICTION_TYPES}')
        self.prediction_type = prediction_type
        self.clip_sample = clip_sample
        self.alphas_cumprod = torch.cumprod(1.0 - make_betas(schedule, train_steps), dim=0)
        self.step_ratio = train_steps // inference_steps
        self.timesteps = [i * self.step_ratio for i in range(inference_steps)][::-1]

    def step(self, model_output: torch.Tensor, t: int, x_t: torch.Tensor) -> torch.Tensor:
        """x_{t-Δ} from x_t and the network's output at timestep ``t``."""
        ab_t = float(self.alphas_cumprod[t])
        prev = t - self.step_ratio
        ab_prev = float(self.alphas_cumprod[prev]) if prev >= 0 else 1.0
        if self.prediction_type == 'epsilon':
            x0 = (x_t - math.sqrt(1 - ab_t) * model_output) / math.sqrt(ab_t)
        else:
            x0 = model_output
        if self.clip_sample:
            x0 = x0.clamp(-1.0, 1.0)
        eps = (x_t - math.sqrt(ab_t) * x0) / math.sqrt(1 - ab_t)
        return math.sqrt(ab_prev) * x0 + math.sqrt(1 - ab_prev) * eps
