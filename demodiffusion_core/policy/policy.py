"""The diffusion / flow-matching policy: pi(a_t..t+H-1 | o_<=t, prompt).

`DiffusionPolicy.sample` is the one sampling entry point:

    actions = policy.sample(obs, prompts, init_actions=None, noise_level=1.0, generator=g)

With `noise_level = 1` it is the base policy: the chunk starts as pure noise and all S
steps run. With `init_actions` and 0 < noise_level < 1 the given chunk is noised to
that level and only the last round(S k) steps run (what DemoDiffusion's `refine` uses);
`noise_level = 0` returns `init_actions` unchanged. The noise is drawn the same way in
every case, so a seed gives the same result whichever way a caller reaches level 1.

Shapes: obs (B, n_obs_steps, obs_dim) raw features (`policy.features`), prompts a
string or B strings, actions (B, H, 8) raw DROID actions (rad/s, gripper in [0, 1]).
A policy trained with `config.demonstrator_conditioning` also takes `demonstrator`
("expert" by default, or "person": `DEMONSTRATORS`); any other policy ignores it.
Whatever `config.action_representation` the network models internally (velocity or
position chunks, `policy.action_space`), these public chunks are velocity chunks.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import nn

from demodiffusion_core.checks import check_unit_interval
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.action_space import from_model_space, to_model_space
from demodiffusion_core.policy.config import DEMONSTRATORS, PolicyConfig, demonstrator_index
from demodiffusion_core.policy.features import network_features
from demodiffusion_core.policy.normalizer import Normalizer
from demodiffusion_core.policy.schedules import (
    cosine_alphas_cumprod,
    ddim_step,
    ddim_timesteps,
    flow_times,
    steps_for_noise_level,
    training_timesteps,
)
from demodiffusion_core.policy.text import EMBED_DIM, PromptEncoder
from demodiffusion_core.policy.unet import ConditionalUnet1D

GRIPPER = 7


class DiffusionPolicy(nn.Module):
    """Network, normalizers, prompt embeddings and schedule of one policy.

    Args:
        config: the policy's configuration.
        obs_normalizer: (config.network_obs_dim,) statistics of the network's
            observation features (`policy.features.network_features`).
        action_normalizer: (8,) statistics of the actions in the network's
            representation (`config.action_representation`: velocities or positions).
        prompt_embeddings: cached sentence embeddings of known prompts (384,).
    """

    def __init__(
        self,
        config: PolicyConfig,
        obs_normalizer: Normalizer,
        action_normalizer: Normalizer,
        prompt_embeddings: dict[str, np.ndarray] | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.obs_normalizer = obs_normalizer
        self.action_normalizer = action_normalizer
        self.prompt_embeddings = {k: np.asarray(v, dtype=np.float32) for k, v in (prompt_embeddings or {}).items()}
        self._encoder = PromptEncoder()
        self.text_proj = nn.Linear(EMBED_DIM, config.text_dim)
        self.net = ConditionalUnet1D(
            config.action_dim,
            config.n_obs_steps * config.network_obs_dim + config.text_dim,
            config.down_dims,
            config.kernel_size,
            config.n_groups,
            config.step_embed_dim,
        )
        # Only when conditioned (so checkpoints written before the field load unchanged),
        # and made after the network, whose initial weights stay those of the same seed.
        self.demonstrator_embed = nn.Embedding(len(DEMONSTRATORS), config.text_dim) if config.demonstrator_conditioning else None
        self.register_buffer("alphas_cumprod", cosine_alphas_cumprod(config.train_timesteps), persistent=False)

    # ---------------------------------------------------------------- conditioning

    def embed_prompts(self, prompts: str | Sequence[str], batch: int) -> torch.Tensor:
        """(B, 384) embeddings: cached ones, the rest encoded (and cached)."""
        if isinstance(prompts, str):
            prompts = [prompts] * batch
        if len(prompts) != batch:
            raise ValidationError(f"prompts: {len(prompts)} given, expected 1 or {batch} (one per observation)")
        missing = sorted({p for p in prompts if p not in self.prompt_embeddings})
        if missing:
            for p, e in zip(missing, self._encoder.encode(missing)):
                self.prompt_embeddings[p] = e
        return torch.from_numpy(np.stack([self.prompt_embeddings[p] for p in prompts]))

    def condition(self, obs_norm: torch.Tensor, text: torch.Tensor, demonstrator: torch.Tensor | None = None) -> torch.Tensor:
        """(B, n_obs, D) normalized observations, (B, 384) text and (B,) demonstrator
        indices into `DEMONSTRATORS` (None: all "expert"; unused without
        `config.demonstrator_conditioning`) -> (B, cond_dim)."""
        prompt = self.text_proj(text)
        if self.demonstrator_embed is not None:
            if demonstrator is None:
                demonstrator = torch.zeros(len(text), dtype=torch.long)
            prompt = prompt + self.demonstrator_embed(demonstrator)
        return torch.cat([obs_norm.flatten(1), prompt], dim=-1)

    def demonstrator_indices(self, demonstrator: str, batch: int) -> torch.Tensor:
        """(B,) index of `demonstrator` in `DEMONSTRATORS`, checked."""
        return torch.full((batch,), demonstrator_index(demonstrator), dtype=torch.long)

    # ---------------------------------------------------------------- training

    def loss(self, obs_norm: torch.Tensor, text: torch.Tensor, actions_norm: torch.Tensor, generator: torch.Generator,
             demonstrator: torch.Tensor | None = None) -> torch.Tensor:
        """Mean squared error of the objective on a normalized batch (`demonstrator`:
        (B,) indices, see `condition`)."""
        cond = self.condition(obs_norm, text, demonstrator)
        eps = torch.randn(actions_norm.shape, generator=generator)
        B = actions_norm.shape[0]
        if self.config.objective == "ddim":
            t = training_timesteps(self.config.train_timesteps, B, self.config.low_noise_fraction, generator)
            abar = self.alphas_cumprod[t].float()[:, None, None]
            x_t = abar.sqrt() * actions_norm + (1 - abar).sqrt() * eps
            target = eps if self.config.prediction == "epsilon" else actions_norm
            return torch.mean((self.net(x_t, t, cond) - target) ** 2)
        t = torch.rand((B,), generator=generator)
        x_t = t[:, None, None] * eps + (1 - t[:, None, None]) * actions_norm
        return torch.mean((self.net(x_t, t * self.config.train_timesteps, cond) - (eps - actions_norm)) ** 2)

    # ---------------------------------------------------------------- sampling

    def _check_inputs(self, obs: np.ndarray, init_actions: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        c = self.config
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim == 2:
            obs = obs[None]
        if obs.ndim != 3 or obs.shape[1:] != (c.n_obs_steps, c.obs_dim):
            raise ValidationError(f"obs: shape {obs.shape}, expected (B, {c.n_obs_steps}, {c.obs_dim})")
        if not np.all(np.isfinite(obs)):
            raise ValidationError("obs: non-finite values, expected finite observation features")
        if init_actions is not None:
            init_actions = np.asarray(init_actions, dtype=np.float64)
            if init_actions.ndim == 2:
                init_actions = init_actions[None]
            want = (len(obs), c.horizon, c.action_dim)
            if init_actions.shape != want:
                raise ValidationError(f"init_actions: shape {init_actions.shape}, expected {want}")
            if not np.all(np.isfinite(init_actions)):
                raise ValidationError("init_actions: non-finite values, expected a finite action chunk")
        return obs, init_actions

    @torch.no_grad()
    def sample(
        self,
        obs: np.ndarray,
        prompts: str | Sequence[str],
        init_actions: np.ndarray | None = None,
        noise_level: float = 1.0,
        generator: torch.Generator | None = None,
        demonstrator: str = DEMONSTRATORS[0],
        noise: np.ndarray | None = None,
    ) -> np.ndarray:
        """Sample (B, H, 8) action chunks; see the module docstring.

        Args:
            obs: (B, n_obs_steps, obs_dim) or (n_obs_steps, obs_dim) raw features.
            prompts: one prompt for all, or one per row.
            init_actions: (B, H, 8) raw chunk to start from (needed when k < 1).
            noise_level: k = s*/S in [0, 1].
            generator: torch generator for the noise (reproducible results).
            demonstrator: whose way of doing the task to sample ("expert" or
                "person"); only a policy with `config.demonstrator_conditioning` uses it.
            noise: (B, H, 8) the standard-normal eps to use instead of drawing it from
                `generator` (for diagnostics that need the draw itself,
                `evaluation.noise_kept`); None draws it, as every caller does.

        Returns:
            (B, H, 8) float64 raw actions, gripper clipped to [0, 1].
        """
        k = check_unit_interval("noise_level", noise_level)
        obs, init_actions = self._check_inputs(obs, init_actions)
        who = self.demonstrator_indices(demonstrator, len(obs))
        if k < 1 and init_actions is None:
            raise ValidationError(f"init_actions: required when noise_level < 1 (got {k})")
        c = self.config
        B = len(obs)
        eps = torch.randn((B, c.horizon, c.action_dim), generator=generator) if noise is None else self._check_noise(noise, B)
        n = steps_for_noise_level(k, c.inference_steps)
        if n == 0:
            return init_actions.copy()
        cond = self.condition(torch.from_numpy(self.normalize_obs(obs)).float(), self.embed_prompts(prompts, B), who)
        a = None if n == c.inference_steps else torch.from_numpy(self.normalize_actions(init_actions)).float()
        x = self._denoise(eps, a, n, cond)
        out = self.denormalize_actions(x.double().numpy())
        out[..., GRIPPER] = np.clip(out[..., GRIPPER], 0.0, 1.0)
        return out

    def _check_noise(self, noise: np.ndarray, batch: int) -> torch.Tensor:
        c = self.config
        noise = np.asarray(noise, dtype=np.float64)
        want = (batch, c.horizon, c.action_dim)
        if noise.shape != want:
            raise ValidationError(f"noise: shape {noise.shape}, expected {want} (one standard-normal draw per action)")
        if not np.all(np.isfinite(noise)):
            raise ValidationError("noise: non-finite values, expected finite standard-normal draws")
        return torch.from_numpy(noise).float()

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """(..., n_obs_steps, obs_dim) raw observations -> (..., n_obs_steps,
        network_obs_dim) the network's normalized features (`config.obs_features`)."""
        return self.obs_normalizer.normalize(network_features(obs, self.config.obs_features))

    def normalize_actions(self, actions: np.ndarray) -> np.ndarray:
        """(..., H, 8) raw velocity chunks -> the network's normalized representation
        (`config.action_representation`, then the action normalizer)."""
        return self.action_normalizer.normalize(to_model_space(actions, self.config.action_representation))

    def denormalize_actions(self, x: np.ndarray) -> np.ndarray:
        """The inverse of `normalize_actions`: (..., H, 8) normalized chunks in the
        network's representation -> raw velocity chunks (gripper not clipped)."""
        return from_model_space(self.action_normalizer.denormalize(np.asarray(x, dtype=np.float64)),
                                self.config.action_representation)

    def noise_scale(self, noise_level: float) -> float:
        """sigma of a refinement at level k: the noised chunk, rescaled to the chunk's
        own scale, is a + sigma eps in normalized units (`refine`'s equation). DDIM:
        sqrt((1 - abar) / abar) at the first of the round(S k) steps run; flow: t0 / (1 - t0).
        0 at k = 0; infinite where the chunk is not used at all (n = S)."""
        c = self.config
        n = steps_for_noise_level(check_unit_interval("noise_level", noise_level), c.inference_steps)
        if n == 0:
            return 0.0
        if n == c.inference_steps:
            return float("inf")
        if c.objective == "ddim":
            abar = float(self.alphas_cumprod[ddim_timesteps(c.train_timesteps, c.inference_steps)[c.inference_steps - n]])
            return float(np.sqrt((1.0 - abar) / abar))
        t0 = float(flow_times(c.inference_steps)[c.inference_steps - n])
        return t0 / (1.0 - t0)

    def _denoise(self, eps: torch.Tensor, a: torch.Tensor | None, n: int, cond: torch.Tensor) -> torch.Tensor:
        """Run the last n of the S steps. a is the normalized chunk to noise (None: start
        from pure noise, the base policy)."""
        c = self.config
        S = c.inference_steps
        B = eps.shape[0]
        if c.objective == "ddim":
            ts = ddim_timesteps(c.train_timesteps, S)[S - n :]
            abar = self.alphas_cumprod.float()
            x = eps if a is None else abar[ts[0]].sqrt() * a + (1 - abar[ts[0]]).sqrt() * eps
            clip: float | torch.Tensor = c.clip_sample
            if a is not None and c.clip_to_chunk:  # (B, 1, A): never below the chunk's own magnitude
                clip = torch.clamp(a.abs().amax(dim=1, keepdim=True), min=c.clip_sample)
            for i, t in enumerate(ts):
                out = self.net(x, torch.full((B,), int(t)), cond)
                if c.prediction == "sample":  # the same update, from the network's x0
                    out = (x - abar[t].sqrt() * out) / (1 - abar[t]).sqrt()
                abar_prev = abar[ts[i + 1]] if i + 1 < len(ts) else torch.tensor(1.0)
                x = ddim_step(x, out, abar[t], abar_prev, clip=clip)
            return x
        times = flow_times(S)[S - n :]
        t0 = float(times[0])
        x = eps if a is None else t0 * eps + (1 - t0) * a
        dt = 1.0 / S
        for t in times:
            v = self.net(x, torch.full((B,), float(t) * c.train_timesteps), cond)
            x = x - dt * v
        return x

    @property
    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
