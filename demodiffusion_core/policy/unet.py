"""Conditional temporal 1-D U-Net over action chunks (after Chi et al., Diffusion Policy).

Residual blocks of Conv1d -> GroupNorm -> Mish, conditioned by FiLM (a per-channel
scale and bias) on the concatenation of a sinusoidal embedding of the diffusion step
(or flow time) and a global condition vector (observation history + prompt).

Shapes: x (B, H, A) actions in, (B, H, A) out. The chunk is zero-padded inside the
network to a length the down/up-sampling can halve and restore, then cropped.
"""
from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    """(B,) step or time values -> (B, dim) sinusoidal features."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half - 1, 1))
        args = t.float()[:, None] * freqs[None]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length-preserving."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int) -> None:
        super().__init__(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish())


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM conditioning between them, plus a residual path."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.block1 = Conv1dBlock(c_in, c_out, kernel, groups)
        self.block2 = Conv1dBlock(c_out, c_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.block1(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        out = self.block2(scale * out + bias)
        return out + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """The noise / velocity prediction network.

    Args:
        action_dim: A, channels of the action chunk.
        cond_dim: size of the global condition vector.
        down_dims: channel widths per level; len(down_dims) - 1 halvings.
        kernel_size, n_groups: conv kernel and GroupNorm groups.
        step_embed_dim: sinusoidal embedding size of the step / time.
    """

    def __init__(
        self,
        action_dim: int,
        cond_dim: int,
        down_dims: tuple[int, ...] = (64, 128, 256),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 128,
    ) -> None:
        super().__init__()
        self.levels = len(down_dims)
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        film_dim = step_embed_dim + cond_dim
        dims = (action_dim, *down_dims)
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == len(down_dims) - 1
            self.down.append(nn.ModuleList([
                ConditionalResidualBlock1D(c_in, c_out, film_dim, kernel_size, n_groups),
                ConditionalResidualBlock1D(c_out, c_out, film_dim, kernel_size, n_groups),
                nn.Conv1d(c_out, c_out, 3, stride=2, padding=1) if not last else nn.Identity(),
            ]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([
            ConditionalResidualBlock1D(mid, mid, film_dim, kernel_size, n_groups),
            ConditionalResidualBlock1D(mid, mid, film_dim, kernel_size, n_groups),
        ])
        self.up = nn.ModuleList()
        reversed_dims = list(reversed(down_dims))
        for c_skip_out, c_in in zip(reversed_dims[:-1], reversed_dims[1:]):
            self.up.append(nn.ModuleList([
                ConditionalResidualBlock1D(2 * c_skip_out, c_in, film_dim, kernel_size, n_groups),
                ConditionalResidualBlock1D(c_in, c_in, film_dim, kernel_size, n_groups),
                nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
            ]))
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], action_dim, 1),
        )

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x (B, H, A), t (B,) step or time, cond (B, cond_dim) -> (B, H, A)."""
        horizon = x.shape[1]
        factor = 2 ** (self.levels - 1)
        padded = -(-horizon // factor) * factor
        h = torch.nn.functional.pad(x.transpose(1, 2), (0, padded - horizon))
        film = torch.cat([self.step_encoder(t), cond], dim=-1)
        skips = []
        for res1, res2, downsample in self.down:
            h = res2(res1(h, film), film)
            skips.append(h)
            h = downsample(h)
        for block in self.mid:
            h = block(h, film)
        for res1, res2, upsample in self.up:
            h = torch.cat([h, skips.pop()], dim=1)  # the highest-resolution skip is unused, as in Chi et al.
            h = upsample(res2(res1(h, film), film))
        h = self.final(h)
        return h[..., :horizon].transpose(1, 2)
