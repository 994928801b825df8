"""DemoDiffusion: refine a retargeted action chunk with a pre-trained diffusion policy.

Equation (2) of the paper, SDEdit on actions. With k = s*/S the noise level and a the
retargeted chunk, normalized with the policy's own statistics:

    x_{s*} = sqrt(abar_{s*}) a + sqrt(1 - abar_{s*}) eps       (DDPM/DDIM)
    x_k    = k eps + (1 - k) a                                (flow matching, t = k)

then only the remaining round(S k) of the S reverse steps run, conditioned on the live
observation, and the result is denormalized. k = 0 returns the retargeted chunk (the
kinematic baseline); k = 1 is the base policy exactly. The noising and the reverse
steps are the policy's own (`DiffusionPolicy.sample`), so no sampling loop is copied.

A prior trained with demonstrator conditioning (`PolicyConfig.demonstrator_conditioning`)
is told whose chunk it refines: by default "person" below k = 1, since DemoDiffusion
refines a retargeted human demonstration, and "expert" at k = 1, where nothing of the
demonstration is left and the policy acts alone as its own default, so k = 1 stays the
base policy exactly. Any other prior, remote ones included, is called as before.

`draws > 1` (an option, not the paper's method, which takes one draw) refines each chunk
with that many independent noise draws in one batch and returns their mean: the pull
that is common to the draws stays, the part that is only the draw's own noise averages
out (the gripper command is averaged too, so the executor's 0.5 threshold takes the
majority). It applies for 0 < k < 1 only: k = 0 is the demo and k = 1 one base-policy
sample, as the limits require.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from demodiffusion_core.checks import check_count, check_unit_interval
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.config import DEMONSTRATORS, demonstrator_index
from demodiffusion_core.policy.policy import DiffusionPolicy


def refine(
    policy: DiffusionPolicy,
    obs: np.ndarray,
    prompt: str | Sequence[str],
    retargeted: np.ndarray,
    noise_level: float,
    generator: torch.Generator | None = None,
    demonstrator: str | None = None,
    draws: int = 1,
    noise: np.ndarray | None = None,
) -> np.ndarray:
    """Refine retargeted chunk(s) at noise level k.

    Args:
        policy: the pre-trained policy.
        obs: (B, n_obs_steps, obs_dim) or (n_obs_steps, obs_dim) observation features.
        prompt: the task instruction (one, or one per row).
        retargeted: (B, H, 8) or (H, 8) retargeted DROID actions (rad/s, gripper [0, 1]).
        noise_level: k = s*/S in [0, 1].
        generator: torch generator of the noise eps.
        demonstrator: who made the retargeted chunk (`policy.config.DEMONSTRATORS`),
            for a prior conditioned on it; ignored by any other. None: "person"
            for k < 1, "expert" (the base policy's default) at k = 1.
        draws: noise draws per chunk, averaged (0 < k < 1; 1 is the paper's method).
        noise: (B, H, 8) or (H, 8) the standard-normal eps itself instead of drawing it
            from `generator` (one draw per chunk: `draws` 1; an in-process policy only).

    Returns:
        Refined actions, same shape as `retargeted`.
    """
    k = check_unit_interval("noise_level", noise_level)
    chunk = np.asarray(retargeted, dtype=np.float64)
    single = chunk.ndim == 2
    want = (policy.config.horizon, policy.config.action_dim)
    if chunk.shape[-2:] != want or chunk.ndim not in (2, 3):
        raise ValidationError(f"retargeted: shape {chunk.shape}, expected (B, {want[0]}, {want[1]}) or {want}")
    if not np.all(np.isfinite(chunk)):
        raise ValidationError("retargeted: non-finite values, expected a finite action chunk")
    if demonstrator is None:
        demonstrator = DEMONSTRATORS[0] if k == 1.0 else "person"
    demonstrator_index(demonstrator)  # a clear error for a name no prior knows
    draws = check_count("draws", draws)
    if k == 0.0:
        return chunk.copy()
    batch = chunk[None] if single else chunk
    options: dict = {"demonstrator": demonstrator} if getattr(policy.config, "demonstrator_conditioning", False) else {}
    if noise is not None:
        if draws != 1:
            raise ValidationError(f"noise: given with draws {draws}, expected draws 1 (one eps per chunk)")
        if not isinstance(policy, DiffusionPolicy):  # a remote policy draws its own eps on the server
            raise ValidationError(f"noise: given to a {type(policy).__name__}, expected an in-process "
                                  "DiffusionPolicy (a remote policy draws its own noise from the request's seed)")
        noise = np.asarray(noise, dtype=np.float64)
        options["noise"] = noise[None] if noise.ndim == 2 else noise
    if draws == 1 or k == 1.0:
        out = policy.sample(obs, prompt, init_actions=batch, noise_level=k, generator=generator, **options)
    else:
        obs_b = np.asarray(obs, dtype=np.float64)
        obs_b = obs_b[None] if obs_b.ndim == 2 else obs_b
        prompts = [prompt] * len(batch) if isinstance(prompt, str) else list(prompt)
        if len(obs_b) != len(batch) or len(prompts) != len(batch):
            raise ValidationError(f"obs: {len(obs_b)} rows and prompt: {len(prompts)} for {len(batch)} chunks, "
                                  "expected one of each per chunk")
        tiled = policy.sample(np.repeat(obs_b, draws, axis=0), [p for p in prompts for _ in range(draws)],
                              init_actions=np.repeat(batch, draws, axis=0), noise_level=k, generator=generator, **options)
        out = np.asarray(tiled).reshape(len(batch), draws, *batch.shape[1:]).mean(axis=1)
    return out[0] if single else out
