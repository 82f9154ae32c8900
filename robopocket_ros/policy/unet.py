"""The conditional 1-D U-Net of Diffusion Policy: temporal convolutions with FiLM conditioning."""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    """Sinusoidal embedding of the diffusion timestep."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        scale = math.log(10000) / max(half - 1, 1)
        freqs = torch.exp(torch.arange(half, device=t.device, dtype=torch.float32) * -scale)
        angles = t.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d → GroupNorm → Mish."""

    def __init__(self, dim_in: int, dim_out: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(dim_in, dim_out, kernel, padding=kernel // 2),
            nn.GroupNorm(groups, dim_out),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)  # type: ignore[no-any-return]


class ConditionalResBlock1D(nn.Module):
    """Two conv blocks; the condition sets a per-channel scale and bias (FiLM) between them."""

    def __init__(self, dim_in: int, dim_out: int, cond_dim: int, kernel: int,
                 groups: int) -> None:
        super().__init__()
        self.conv1 = Conv1dBlock(dim_in, dim_out, kernel, groups)
        self.conv2 = Conv1dBlock(dim_out, dim_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, dim_out * 2))
        self.residual = nn.Conv1d(dim_in, dim_out, 1) if dim_in != dim_out else nn.Identity()
        self.dim_out = dim_out

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.conv1(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        out = scale * out + bias
        return self.conv2(out) + self.residual(x)  # type: ignore[no-any-return]


class ConditionalUnet1D(nn.Module):
    """Denoiser ε(x_t, t, c) or x̂0(x_t, t, c) over action sequences (B, T, action_dim)."""

    def __init__(self, action_dim: int, global_cond_dim: int, down_dims: tuple[int, ...],
                 kernel: int = 5, step_embed_dim: int = 128, groups: int = 8) -> None:
        super().__init__()
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, step_embed_dim * 4),
            nn.Mish(),
            nn.Linear(step_embed_dim * 4, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        dims = (action_dim, *down_dims)
        pairs = list(itertools.pairwise(dims))
        self.down = nn.ModuleList()
        for i, (d_in, d_out) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(nn.ModuleList([
                ConditionalResBlock1D(d_in, d_out, cond_dim, kernel, groups),
                ConditionalResBlock1D(d_out, d_out, cond_dim, kernel, groups),
                nn.Conv1d(d_out, d_out, 3, stride=2, padding=1) if not last else nn.Identity(),
            ]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([
            ConditionalResBlock1D(mid, mid, cond_dim, kernel, groups),
            ConditionalResBlock1D(mid, mid, cond_dim, kernel, groups),
        ])
        self.up = nn.ModuleList()
        # As in Diffusion Policy: every up level upsamples, the first level's skip is unused.
        for d_in, d_out in reversed(pairs[1:]):
            self.up.append(nn.ModuleList([
                ConditionalResBlock1D(d_out * 2, d_in, cond_dim, kernel, groups),
                ConditionalResBlock1D(d_in, d_in, cond_dim, kernel, groups),
                nn.ConvTranspose1d(d_in, d_in, 4, stride=2, padding=1),
            ]))
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel, groups),
            nn.Conv1d(down_dims[0], action_dim, 1),
        )

    def forward(self, sample: torch.Tensor, timesteps: torch.Tensor,
                global_cond: torch.Tensor) -> torch.Tensor:
        """``sample`` (B, T, A), ``timesteps`` (B,), ``global_cond`` (B, C) → (B, T, A)."""
        x = sample.transpose(1, 2)
        cond = torch.cat([self.step_encoder(timesteps), global_cond], dim=-1)
        skips = []
        for level in self.down:
            res1, res2, down = level[0], level[1], level[2]  # type: ignore[index]
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for block in self.mid:
            x = block(x, cond)
        for level in self.up:
            res1, res2, up = level[0], level[1], level[2]  # type: ignore[index]
            x = torch.cat([x, skips.pop()], dim=1)
            x = res2(res1(x, cond), cond)
            x = up(x)
        return self.final(x).transpose(1, 2)  # type: ignore[no-any-return]
