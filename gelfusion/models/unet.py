"""ConditionalUnet1D of Diffusion Policy: a 1D temporal U-Net over the action chunk, FiLM-conditioned.

Reads like the figure: step embedding + global condition -> FiLM (scale, bias) in every residual
block; down path (two blocks, downsample), two middle blocks, up path (skip concat, two blocks,
upsample), final conv. No local-condition branch: the policy conditions globally only.
"""

from __future__ import annotations

import math

import torch
from einops import rearrange
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    """Diffusion step t -> (B, dim) sin/cos features at geometric frequencies."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device) * (-math.log(10000.0) / (half - 1)))
        angles = t.float()[:, None] * freqs[None]  # (B, half)
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length preserving."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int):
        super().__init__(
            nn.Conv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_ch),
            nn.Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; the condition sets a per-channel scale and bias between them (FiLM)."""

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = Conv1dBlock(in_ch, out_ch, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_ch, out_ch, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        self.residual = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        # x (B, C_in, T), film (B, 2 C_out) = self.film(cond)
        scale, bias = rearrange(film, "b (two c) -> two b c 1", two=2)
        h = self.block1(x) * scale + bias
        return self.block2(h) + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Predicts the noise (B, T, action_dim) from a noisy action chunk, the step and the condition."""

    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        down_dims: tuple[int, ...] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 128,
    ):
        super().__init__()
        self.step_embedding = SinusoidalStepEmbedding(step_embed_dim)
        self.step_encoder = nn.Sequential(
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        dims = [action_dim, *down_dims]
        levels = list(zip(dims[:-1], dims[1:]))  # (in, out) channels per level

        def block(i, o):
            return ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for level, (c_in, c_out) in enumerate(levels):
            last = level == len(levels) - 1
            resample = nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([block(c_in, c_out), block(c_out, c_out), resample]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(levels[1:]):
            # input: the deeper features concatenated with the skip of the same level
            upsample = nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1)
            self.up.append(nn.ModuleList([block(2 * c_out, c_in), block(c_in, c_in), upsample]))
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], action_dim, 1),
        )

    def residual_blocks(self) -> list[ConditionalResidualBlock1D]:
        """Every FiLM-conditioned block, in the order `forward_film` consumes their FiLM vectors."""
        blocks = [b for level in self.down for b in level[:2]] + list(self.mid)
        return blocks + [b for level in self.up for b in level[:2]]

    def step_features(self, timestep: torch.Tensor, batch: int, dtype: torch.dtype) -> torch.Tensor:
        """Diffusion step -> (B, step_embed_dim) embedding."""
        timestep = torch.as_tensor(timestep, device=self.final[1].weight.device).expand(batch)
        return self.step_encoder(self.step_embedding(timestep).to(dtype))

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor):
        # sample (B, T, action_dim); timestep (B,) or scalar; global_cond (B, global_cond_dim)
        step = self.step_features(timestep, sample.shape[0], sample.dtype)
        cond = torch.cat([step, global_cond.to(sample.dtype)], dim=-1)  # (B, cond_dim)
        return self.forward_film(sample, [block.film(cond) for block in self.residual_blocks()])

    def forward_film(self, sample: torch.Tensor, films: list[torch.Tensor]) -> torch.Tensor:
        """The U path given each residual block's FiLM vector (B, 2 C) (see `residual_blocks`)."""
        x = rearrange(sample, "b t a -> b a t")
        films = iter(films)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, next(films)), next(films))
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, next(films))
        for block1, block2, upsample in self.up:  # the top level's skip stays unused, as in DP
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(block2(block1(x, next(films)), next(films)))
        return rearrange(self.final(x), "b a t -> b t a")
