"""The network of a diffusion policy: image encoder + low-dim observation → conditional U-Net."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from robopocket_ros.policy.config import PolicyConfig
from robopocket_ros.policy.encoder import build_encoder
from robopocket_ros.policy.errors import PolicyError
from robopocket_ros.policy.schedulers import DDIMSampler, DDPMNoise
from robopocket_ros.policy.unet import ConditionalUnet1D

Encoder = Callable[[torch.Tensor], torch.Tensor]
"""Images (B, 3, H, W) uint8 → features (B, F): the encoder or a compiled copy of it."""
Denoiser = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
"""(x_t, timesteps, condition) → network output: the U-Net or a compiled copy of it."""


class DiffusionModel(nn.Module):
    """Encoder and denoiser, with the DDPM training loss and DDIM sampling.

    Inputs are already normalised (see :class:`~robopocket_ros.policy.normalizer.Normalizer`)
    except images, which stay uint8 (B, 3, H, W): the encoder normalises them itself.
    """

    def __init__(self, config: PolicyConfig, load_pretrained: bool = True) -> None:
        super().__init__()
        self.config = config
        self.encoder: nn.Module | None = None
        image_dim = 0
        if config.observation.image_size is not None:
            self.encoder = build_encoder(config.encoder, load_weights=load_pretrained)
            image_dim = int(self.encoder.out_dim) * config.observation.arm_count  # type: ignore[arg-type]
        self.low_dim_encoder: nn.Module | None = None
        low_dim = config.low_dim_size
        if config.low_dim_mlp:
            layers: list[nn.Module] = []
            for width in config.low_dim_mlp:
                layers += [nn.Linear(low_dim, width), nn.Mish()]
                low_dim = width
            self.low_dim_encoder = nn.Sequential(*layers)
        self.condition_dim = image_dim + low_dim
        """Width of the global condition the U-Net takes."""
        self.unet = ConditionalUnet1D(
            config.action_dim, self.condition_dim, config.down_dims,
            config.kernel_size, config.step_embed_dim, config.n_groups)
        self.noise = DDPMNoise(config.train_steps, config.beta_schedule)
        self.sampler = DDIMSampler(config.train_steps, config.inference_steps,
                                   config.beta_schedule, config.prediction_type,
                                   config.clip_sample)

    def encoder_parameters(self) -> list[nn.Parameter]:
        """Parameters of the image encoder (their own learning rate)."""
        return [] if self.encoder is None else list(self.encoder.parameters())

    def denoiser_parameters(self) -> list[nn.Parameter]:
        """Parameters of the U-Net and of the low-dim MLP (both at the U-Net's LR)."""
        mlp = [] if self.low_dim_encoder is None else list(self.low_dim_encoder.parameters())
        return list(self.unet.parameters()) + mlp

    def condition(self, image: torch.Tensor | None, low_dim: torch.Tensor,
                  encoder: Encoder | None = None) -> torch.Tensor:
        """Global condition (B, C): image features then the normalised low-dim vector
        (through the low-dim MLP, if any); ``encoder`` replaces the module (a compiled copy
        of it).

        A bimanual image holds the arms' views side by side (B, 3, H, arms · H): each view
        goes through the same encoder and the features are concatenated in arm order.
        """
        parts = []
        if self.encoder is not None:
            if image is None:
                raise PolicyError('this policy takes an image but none was given')
            encode = self.encoder if encoder is None else encoder
            arms = self.config.observation.arm_count
            if arms == 1:
                parts.append(encode(image))
            else:
                features = encode(torch.cat(image.chunk(arms, dim=-1), dim=0))
                parts.append(torch.cat(features.chunk(arms, dim=0), dim=-1))
        parts.append(low_dim if self.low_dim_encoder is None else self.low_dim_encoder(low_dim))
        return torch.cat(parts, dim=-1)

    def loss(self, image: torch.Tensor | None, low_dim: torch.Tensor, action: torch.Tensor,
             mask: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Masked DDPM loss: MSE of the prediction over the action steps where ``mask``.

        Masked steps (past the episode end) are zeroed before noising, so whatever a window
        holds there influences neither the loss nor the network's input.
        """
        cond = self.condition(image, low_dim)
        weight = mask.to(action.dtype).unsqueeze(-1)
        action = action * weight
        noise = torch.randn(action.shape, device=action.device, dtype=action.dtype,
                            generator=generator)
        t = self.noise.sample_timesteps(action.shape[0], action.device, generator)
        noisy = self.noise.add_noise(action, noise, t)
        pred: torch.Tensor = self.unet(noisy, t, cond)
        target = noise if self.config.prediction_type == 'epsilon' else action
        denom = (weight.sum() * pred.shape[-1]).clamp(min=1.0)
        return ((pred - target) ** 2 * weight).sum() / denom

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: torch.Generator | None = None,
               denoiser: Denoiser | None = None, noise: torch.Tensor | None = None
               ) -> torch.Tensor:
        """Normalised action sequences (B, pred_horizon, A) by DDIM from Gaussian noise
        drawn from ``generator``, or from the given initial ``noise`` (B, pred_horizon, A);
        ``denoiser`` replaces the U-Net (a compiled copy of it: same noise, same steps)."""
        net = self.unet if denoiser is None else denoiser
        shape = (cond.shape[0], self.config.pred_horizon, self.config.action_dim)
        if noise is None:
            x = torch.randn(shape, device=cond.device, dtype=cond.dtype, generator=generator)
        elif tuple(noise.shape) != shape:
            raise PolicyError(f'initial noise must be {shape}, got {tuple(noise.shape)}')
        else:
            x = noise.to(device=cond.device, dtype=cond.dtype)
        for t in self.sampler.timesteps:
            steps = torch.full((shape[0],), t, device=cond.device, dtype=torch.long)
            x = self.sampler.step(net(x, steps, cond), t, x)
        return x
