"""Policy configurations: network size, objective, schedule and training budget."""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Literal

from demodiffusion_core.checks import check_unit_interval
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.action_space import REPRESENTATIONS
from demodiffusion_core.policy.features import NETWORK_OBS_DIMS

Objective = Literal["ddim", "flow"]
Prediction = Literal["epsilon", "sample"]

#: What a checkpoint written before a field existed was trained with.
LEGACY_FIELDS = {"action_normalization": "minmax", "prediction": "epsilon", "clip_sample": 1.0,
                 "action_representation": "velocity", "demonstrator_conditioning": False, "clip_to_chunk": False,
                 "obs_features": "absolute"}

#: Who made a training episode's actions (a dataset folder's manifest says which:
#: `sim dataset --demonstrator`): "expert", a robot-native controller (the scripted
#: experts, teleoperation), or "person", a person's hand retargeted to the gripper.
#: The first is what a policy without a demonstrator is told.
DEMONSTRATORS: tuple[str, ...] = ("expert", "person")


def demonstrator_index(name: str) -> int:
    """The index of `name` in `DEMONSTRATORS`; a ValidationError naming it otherwise."""
    if name not in DEMONSTRATORS:
        raise ValidationError(f"demonstrator: {name!r}, expected one of {', '.join(DEMONSTRATORS)}")
    return DEMONSTRATORS.index(name)


@dataclass(frozen=True)
class PolicyConfig:
    """Everything that defines a policy and how it is trained.

    Attributes:
        name: config name ("tiny", "default", ...).
        objective: "ddim" (DDPM training with epsilon prediction, DDIM sampling) or
            "flow" (flow matching, openpi convention: t = 1 noise, t = 0 data,
            x_t = t eps + (1 - t) a, the network predicts eps - a).
        horizon: H, actions predicted per call (DROID layout: 10).
        n_obs_steps: observations the policy is conditioned on (the current one and
            n_obs_steps - 1 before it).
        action_dim: 7 joint velocities + gripper closing.
        obs_dim: per-step observation vector size (see `policy.features`): what a
            caller passes, whatever `obs_features` feeds the network.
        obs_features: what the network is fed of each observation
            (`policy.features.network_features`): "absolute" (the 28 values, the
            default and every checkpoint written before the field) or "relative"
            (also the target's and the goal's positions from the TCP, in the TCP's
            frame: 34 values). The observation normalizer's statistics are those of
            the network's features.
        action_normalization: how the action range mapped onto [-1, 1] is chosen:
            "minmax", "quantile" (1st..99th percentile) or "std" (mean +- one
            standard deviation); see `policy.normalizer`. "std" by default: it was
            the largest measured lever on refinement fidelity (`bench fidelity`,
            README "Refinement fidelity"): with min-max the dataset's velocity-limit
            extremes set a scale 7-17x the actions' spread, so a low noise level
            already buried a demonstration's chunk.
        prediction: what the DDIM network predicts: "epsilon" (the noise) or
            "sample" (the clean chunk x0). Flow matching always predicts eps - a.
        clip_sample: DDIM clamps its x0 estimate to [-clip_sample, clip_sample]
            (normalized units) at every step: 5 standard deviations by default
            (with min-max normalization, 1 was the data's whole range).
        clip_to_chunk: when refining (0 < k < 1), widen that clamp, per chunk and
            action dimension, to the refined chunk's own largest magnitude, so the
            clamp never cuts what the demonstration itself commands. A person's
            retargeted chunks reach 7.4 standard deviations of the robot data
            (catch-up motions at the velocity limits; 14 % of the evaluation demos'
            chunks pass 5), and the fixed clamp cut them at every step, at any k > 0
            (`bench.noise_kept`, README "What refinement's deviation is made of").
            The base policy (k = 1) is unchanged. False in every checkpoint written
            before the field existed, so they sample as they did.
        action_representation: what the network models (`policy.action_space`):
            "velocity" (the DROID joint-velocity chunk itself) or "position" (each
            chunk as joint displacements from its starting configuration,
            p_i = dt sum_{j<=i} v_j). The normalizer statistics, the training targets
            and refinement's noising live in that representation; sample/refine take
            and return velocity chunks either way.
        demonstrator_conditioning: the network is also told who made the chunk
            (`DEMONSTRATORS`): one learned vector per demonstrator, added to the
            projected prompt embedding. A prior trained on a robot expert's data and a
            person's together can then keep the two ways of doing a task apart: the
            base policy asks for the expert's, DemoDiffusion's refinement of a human
            demonstration for the person's (`refine`). False (the default, and every
            checkpoint written before the field) conditions on nothing of the kind.
        down_dims: channel widths of the U-Net levels.
        kernel_size: 1-D convolution kernel.
        n_groups: GroupNorm groups.
        step_embed_dim: sinusoidal step embedding size.
        text_dim: size of the prompt embedding fed to the network (projected from
            the text encoder's output).
        train_timesteps: DDPM training steps (cosine schedule).
        low_noise_fraction: the share of each DDIM training batch whose timestep is
            drawn from the lower half of the schedule (t < train_timesteps / 2, the
            levels refinement denoises from at k < 0.5) instead of from all of it.
            0 (the default, and every checkpoint written before the field) samples t
            uniformly; f puts (1 + f) / 2 of the batch in the lower half, so that half
            gets 1 + f times the uniform weight and the upper half 1 - f times. The
            low-noise lever (README "Refinement fidelity"). DDIM only (refused with flow).
        inference_steps: S, DDIM or Euler steps of a full sample.
        batch_size, learning_rate, weight_decay, train_steps, warmup_steps: training.
        ema_decay: EMA of the weights used for sampling.
        seed: training seed.
        log_every: loss logging period (steps).
    """

    name: str = "default"
    objective: Objective = "ddim"
    horizon: int = 10
    n_obs_steps: int = 2
    action_dim: int = 8
    obs_dim: int = 28
    obs_features: str = "absolute"
    action_normalization: str = "std"
    prediction: str = "epsilon"
    clip_sample: float = 5.0
    clip_to_chunk: bool = True
    action_representation: str = "velocity"
    demonstrator_conditioning: bool = False
    down_dims: tuple[int, ...] = (64, 128, 256)
    kernel_size: int = 3
    n_groups: int = 8
    step_embed_dim: int = 64
    text_dim: int = 64
    train_timesteps: int = 100
    low_noise_fraction: float = 0.0
    inference_steps: int = 20
    batch_size: int = 128
    learning_rate: float = 5e-4
    weight_decay: float = 1e-6
    train_steps: int = 6000
    warmup_steps: int = 200
    ema_decay: float = 0.995
    seed: int = 0
    log_every: int = 50

    def __post_init__(self) -> None:
        if self.objective not in ("ddim", "flow"):
            raise ValidationError(f"objective: {self.objective!r}, expected 'ddim' or 'flow'")
        for name in ("horizon", "n_obs_steps", "train_timesteps", "inference_steps", "batch_size", "train_steps"):
            if int(getattr(self, name)) < 1:
                raise ValidationError(f"{name}: {getattr(self, name)!r}, expected an integer >= 1")
        if self.action_normalization not in ("minmax", "quantile", "std"):
            raise ValidationError(f"action_normalization: {self.action_normalization!r}, "
                                  "expected 'minmax', 'quantile' or 'std'")
        if self.prediction not in ("epsilon", "sample"):
            raise ValidationError(f"prediction: {self.prediction!r}, expected 'epsilon' or 'sample'")
        if self.action_representation not in REPRESENTATIONS:
            raise ValidationError(f"action_representation: {self.action_representation!r}, "
                                  f"expected one of {', '.join(repr(r) for r in REPRESENTATIONS)}")
        if self.obs_features not in NETWORK_OBS_DIMS:
            raise ValidationError(f"obs_features: {self.obs_features!r}, "
                                  f"expected one of {', '.join(repr(k) for k in NETWORK_OBS_DIMS)}")
        check_unit_interval("low_noise_fraction", self.low_noise_fraction)
        if self.low_noise_fraction and self.objective != "ddim":
            raise ValidationError(f"low_noise_fraction: {self.low_noise_fraction!r} applies to DDIM training only "
                                  f"(objective {self.objective!r} samples its times uniformly); expected 0")
        if not self.clip_sample > 0:
            raise ValidationError(f"clip_sample: {self.clip_sample!r}, expected > 0")
        if self.inference_steps > self.train_timesteps and self.objective == "ddim":
            raise ValidationError("inference_steps: more DDIM steps than training timesteps")
        if not isinstance(self.clip_to_chunk, bool):
            raise ValidationError(f"clip_to_chunk: {self.clip_to_chunk!r}, expected true or false")
        if not isinstance(self.demonstrator_conditioning, bool):
            raise ValidationError(f"demonstrator_conditioning: {self.demonstrator_conditioning!r}, expected true or false")
        object.__setattr__(self, "down_dims", tuple(int(d) for d in self.down_dims))
        if any(d % self.n_groups for d in self.down_dims):
            raise ValidationError(f"down_dims {self.down_dims} must be multiples of n_groups {self.n_groups}")

    @property
    def network_obs_dim(self) -> int:
        """Values per observation step the network is fed (`obs_features`)."""
        return NETWORK_OBS_DIMS[self.obs_features]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "PolicyConfig":
        data = {**LEGACY_FIELDS, **data}
        data["down_dims"] = tuple(data.get("down_dims", cls.down_dims))
        return cls(**data)

    def with_(self, **changes: object) -> "PolicyConfig":
        return replace(self, **changes)


#: Named configurations for `demodiffusion train --config NAME`.
CONFIGS: dict[str, PolicyConfig] = {
    # Trains in seconds: for tests.
    "tiny": PolicyConfig(name="tiny", down_dims=(16, 32), n_groups=4, step_embed_dim=16, text_dim=8,
                         kernel_size=3, train_steps=60, warmup_steps=5, batch_size=32, inference_steps=10,
                         train_timesteps=50, log_every=10, learning_rate=2e-3, ema_decay=0.9),
    "tiny-flow": PolicyConfig(name="tiny-flow", objective="flow", down_dims=(16, 32), n_groups=4, step_embed_dim=16,
                              text_dim=8, kernel_size=3, train_steps=60, warmup_steps=5, batch_size=32,
                              inference_steps=10, train_timesteps=50, log_every=10, learning_rate=2e-3,
                              ema_decay=0.9),
    # DDIM predicting the clean chunk (x0) instead of the noise: the prediction-target lever.
    "tiny-sample": PolicyConfig(name="tiny-sample", prediction="sample", down_dims=(16, 32), n_groups=4,
                                step_embed_dim=16, text_dim=8, kernel_size=3, train_steps=60, warmup_steps=5,
                                batch_size=32, inference_steps=10, train_timesteps=50, log_every=10,
                                learning_rate=2e-3, ema_decay=0.9),
    # The bundled policy: 3.1M parameters, 6000 steps at batch 128: 30-60 minutes on 2 cores.
    "default": PolicyConfig(name="default"),
    "default-flow": PolicyConfig(name="default-flow", objective="flow"),
    # The network-size lever (README "Refinement fidelity"): every U-Net level 1.5x as
    # wide, 2.25x the parameters (7.0M; a 26 MB checkpoint, over the bundled prior's 20 MB).
    "default-wide": PolicyConfig(name="default-wide", down_dims=(96, 192, 384)),
    # The demonstrator lever (docs/protocol.md, amendment 5): the default network, also
    # told whether a chunk is a robot expert's or a retargeted person's.
    "default-demonstrator": PolicyConfig(name="default-demonstrator", demonstrator_conditioning=True),
    # The low-noise lever (README "Refinement fidelity"): the default network, trained with
    # half of every batch's timesteps drawn from the lower half of the schedule, where
    # refinement works at k < 0.5 (1.5x the uniform weight there, 0.5x above).
    "default-lownoise": PolicyConfig(name="default-lownoise", low_noise_fraction=0.5),
    # The observation lever (docs/protocol.md, amendment 14): the default network, also
    # fed where the target and the goal are from the gripper, in the gripper's frame.
    "default-relative": PolicyConfig(name="default-relative", obs_features="relative"),
}


def get_config(name: str) -> PolicyConfig:
    try:
        return CONFIGS[name]
    except KeyError:
        raise ValidationError(f"config: unknown {name!r}, expected one of {', '.join(CONFIGS)}") from None


