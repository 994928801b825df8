"""Noise schedules and the reverse-process steps of both objectives.

DDPM/DDIM: a cosine ("squaredcos_cap_v2") schedule over `train_timesteps`; sampling
uses S evenly spaced timesteps (T/S apart, descending), deterministic DDIM (eta = 0).
Flow matching (openpi): t = 1 is noise, t = 0 data, x_t = t eps + (1 - t) a; the
network predicts v = eps - a; Euler steps of size 1/S from t down to 0.

Both expose the same idea of a *step grid* of S points. Starting at grid index
n = round(S k) from the end runs the last n steps: that is how a noise level k in
[0, 1] maps onto the schedule (k = 1 runs all S steps from pure noise).
"""
from __future__ import annotations

import math

import numpy as np
import torch


def cosine_alphas_cumprod(train_timesteps: int, max_beta: float = 0.999) -> torch.Tensor:
    """(T,) float64 alpha-bar of the cosine schedule of Nichol and Dhariwal."""

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - alpha_bar((i + 1) / train_timesteps) / alpha_bar(i / train_timesteps), max_beta) for i in range(train_timesteps)]
    return torch.cumprod(1.0 - torch.tensor(betas, dtype=torch.float64), dim=0)


def training_timesteps(train_timesteps: int, batch: int, low_noise_fraction: float,
                       generator: torch.Generator) -> torch.Tensor:
    """(batch,) int64 DDPM timesteps of one training batch.

    Uniform over [0, train_timesteps), except that each item, with probability
    `low_noise_fraction`, is drawn uniformly from the lower half [0, train_timesteps // 2)
    instead. With 0 the draws are exactly `torch.randint(0, T, (batch,), generator)`.
    """
    t = torch.randint(0, train_timesteps, (batch,), generator=generator)
    if low_noise_fraction > 0:
        low = torch.randint(0, max(train_timesteps // 2, 1), (batch,), generator=generator)
        t = torch.where(torch.rand((batch,), generator=generator) < low_noise_fraction, low, t)
    return t


def ddim_timesteps(train_timesteps: int, steps: int) -> np.ndarray:
    """(S,) descending training timesteps visited by a full DDIM sample."""
    ratio = train_timesteps // steps
    return (np.arange(steps) * ratio)[::-1].copy()


def steps_for_noise_level(noise_level: float, steps: int) -> int:
    """n = round(S k): how many of the S steps a refinement at level k runs."""
    return int(round(noise_level * steps))


def ddim_step(
    x: torch.Tensor, eps_hat: torch.Tensor, abar_t: torch.Tensor, abar_prev: torch.Tensor,
    clip: float | torch.Tensor = 1.0,
) -> torch.Tensor:
    """One deterministic DDIM update from timestep t to the previous grid point; the x0
    estimate is clamped to [-clip, clip] (a number, or a tensor broadcast against x)."""
    x0 = (x - torch.sqrt(1 - abar_t) * eps_hat) / torch.sqrt(abar_t)
    x0 = x0.clamp(-clip, clip)
    eps_hat = (x - torch.sqrt(abar_t) * x0) / torch.sqrt(1 - abar_t)
    return torch.sqrt(abar_prev) * x0 + torch.sqrt(1 - abar_prev) * eps_hat


def flow_times(steps: int) -> np.ndarray:
    """(S,) descending times 1, 1 - 1/S, ..., 1/S at which Euler steps start."""
    return (np.arange(steps, 0, -1) / steps).astype(np.float64)
