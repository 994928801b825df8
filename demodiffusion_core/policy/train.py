"""Training the policy: AdamW with warmup + cosine decay, EMA weights, resumable.

Deterministic for a config seed on one machine: the batch order and the noise come
from one `torch.Generator`, and torch runs with deterministic algorithms.

Resuming: every `checkpoint_every` steps the full training state (weights, EMA,
optimizer, scheduler, generator, loss record) is written beside the output as
`<out>.state`; `train(..., resume=True)` continues from it. The final checkpoint holds
the EMA weights.
"""
from __future__ import annotations

import copy
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.action_space import to_model_space
from demodiffusion_core.policy.checkpoint import save_checkpoint
from demodiffusion_core.policy.config import DEMONSTRATORS, PolicyConfig
from demodiffusion_core.policy.data import TrainingWindows, load_windows
from demodiffusion_core.policy.features import network_features
from demodiffusion_core.policy.normalizer import Normalizer
from demodiffusion_core.policy.policy import DiffusionPolicy
from demodiffusion_core.policy.text import PromptEncoder


@dataclass(frozen=True)
class TrainResult:
    """What `train` did; `to_json` gives the CLI's --json object."""

    initial_loss: float
    final_loss: float
    steps: int
    seconds: float
    checkpoint: str
    losses: tuple[tuple[int, float], ...]

    def to_json(self) -> dict:
        return {"initial_loss": self.initial_loss, "final_loss": self.final_loss, "steps": self.steps,
                "seconds": self.seconds, "checkpoint": self.checkpoint}


def build_policy(config: PolicyConfig, windows: TrainingWindows, encoder: PromptEncoder | None = None) -> DiffusionPolicy:
    """A fresh policy with normalizers fitted on the windows and the prompts embedded."""
    features = network_features(windows.obs, config.obs_features)  # statistics of what the net is fed
    obs_norm = Normalizer.fit(features.reshape(-1, features.shape[-1]))
    modelled = to_model_space(windows.actions, config.action_representation)  # statistics of what the net models
    act_norm = Normalizer.fit(modelled.reshape(-1, modelled.shape[-1]), config.action_normalization)
    embeddings = (encoder or PromptEncoder()).encode(list(windows.prompts))
    torch.manual_seed(config.seed)
    return DiffusionPolicy(config, obs_norm, act_norm, dict(zip(windows.prompts, embeddings)))


#: The training-budget fields a fine-tuning run takes from its own config; the rest
#: (network, objective, normalization) comes from the checkpoint it starts from.
BUDGET_FIELDS = ("batch_size", "learning_rate", "weight_decay", "train_steps", "warmup_steps", "ema_decay", "seed",
                 "log_every")


def init_policy(init: str | os.PathLike, config: PolicyConfig, windows: TrainingWindows,
                encoder: PromptEncoder | None = None) -> DiffusionPolicy:
    """A policy to fine-tune: the weights, normalizers and prompt embeddings of the
    checkpoint `init`, with `config`'s training budget, and the windows' new prompts
    embedded. The checkpoint's normalizers are kept, so its noise levels keep their
    meaning in rad/s."""
    from demodiffusion_core.policy.checkpoint import load_policy

    base, _ = load_policy(init)
    c = base.config
    if (windows.obs.shape[1:], windows.actions.shape[1:]) != ((c.n_obs_steps, c.obs_dim), (c.horizon, c.action_dim)):
        raise ValidationError(f"--init {init}: the checkpoint takes observations ({c.n_obs_steps}, {c.obs_dim}) and "
                              f"chunks ({c.horizon}, {c.action_dim}); the data give {windows.obs.shape[1:]} and "
                              f"{windows.actions.shape[1:]}")
    tuned = c.with_(**{name: getattr(config, name) for name in BUDGET_FIELDS})
    new = [p for p in windows.prompts if p not in base.prompt_embeddings]
    embeddings = dict(base.prompt_embeddings)
    if new:
        embeddings.update(zip(new, (encoder or PromptEncoder()).encode(new)))
    policy = DiffusionPolicy(tuned, base.obs_normalizer, base.action_normalizer, embeddings)
    policy.load_state_dict(base.state_dict())
    return policy


def _lr_factor(step: int, config: PolicyConfig) -> float:
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.train_steps - config.warmup_steps)
    return 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    with torch.no_grad():
        for pe, pm in zip(ema.parameters(), model.parameters()):
            pe.mul_(decay).add_(pm, alpha=1 - decay)


def _check_resumable(state: dict, state_path: Path, config: PolicyConfig, dataset_hash: str) -> None:
    """Refuse to continue a training state written for another config or dataset (a
    state from before these fields were recorded is taken as it is)."""
    recorded = state.get("config")
    if recorded is not None:
        wanted = config.to_dict()
        differ = [f"{k} {recorded.get(k)!r} (this run: {v!r})" for k, v in wanted.items() if recorded.get(k) != v]
        if differ:
            raise ValidationError(f"resume: {state_path} was written by a training with {', '.join(differ)}; "
                                  "expected the same config, seed and budget. Delete it, or drop --resume, "
                                  "or write to another --out")
    if state.get("dataset_hash") not in (None, dataset_hash):
        raise ValidationError(f"resume: {state_path} was written on datasets with hash {state['dataset_hash'][:8]}..., "
                              f"these have {dataset_hash[:8]}...; expected the same data")


def train(
    config: PolicyConfig,
    data_dir: str | os.PathLike | Sequence[str | os.PathLike],
    out: str | os.PathLike,
    *,
    resume: bool = False,
    checkpoint_every: int = 500,
    progress: Callable[[int, float], None] | None = None,
    encoder: PromptEncoder | None = None,
    init: str | os.PathLike | None = None,
) -> TrainResult:
    """Train a policy on a dataset folder and write its checkpoint to `out`.

    Args:
        config: network, objective and training budget.
        data_dir: a folder written by `demodiffusion sim dataset`, or several
            (`policy.data.dataset_files`: trained on together).
        out: checkpoint path.
        resume: continue from `<out>.state` if it exists (refused with a
            ValidationError if that state was written for another config, seed,
            budget or dataset).
        checkpoint_every: steps between training-state saves.
        progress: called as progress(step, loss) after every step.
        encoder: prompt encoder (shared across calls in tests).
        init: fine-tune this checkpoint instead of starting from random weights
            (`init_policy`); `config` then gives only the training budget.
    """
    torch.use_deterministic_algorithms(True)
    start_time = time.perf_counter()
    out = Path(out)
    state_path = out.with_name(out.name + ".state")
    windows = load_windows(data_dir, config.horizon, config.n_obs_steps)
    policy = init_policy(init, config, windows, encoder) if init else build_policy(config, windows, encoder)
    config = policy.config
    ema = copy.deepcopy(policy)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: _lr_factor(s, config))
    generator = torch.Generator().manual_seed(config.seed)
    losses: list[tuple[int, float]] = []
    step = 0
    elapsed_before = 0.0
    if resume and state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=False)
        _check_resumable(state, state_path, config, windows.dataset_hash)
        policy.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        generator.set_state(state["generator"])
        losses, step, elapsed_before = list(state["losses"]), state["step"], state["seconds"]

    obs = torch.from_numpy(policy.normalize_obs(windows.obs)).float()
    actions = torch.from_numpy(policy.normalize_actions(windows.actions)).float()
    text = torch.from_numpy(np.stack([policy.prompt_embeddings[p] for p in windows.prompts]))
    prompt_index = torch.from_numpy(windows.prompt_index).long()
    demonstrator = torch.from_numpy(windows.demonstrator_index).long()
    policy.train()
    window_losses: list[float] = []
    while step < config.train_steps:
        idx = torch.randint(0, len(windows), (config.batch_size,), generator=generator)
        loss = policy.loss(obs[idx], text[prompt_index[idx]], actions[idx], generator, demonstrator[idx])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        optimizer.step()
        scheduler.step()
        _ema_update(ema, policy, config.ema_decay if step >= config.warmup_steps else 0.0)
        step += 1
        value = loss.item()
        window_losses.append(value)
        if step % config.log_every == 0 or step == config.train_steps or step == 1:
            losses.append((step, float(np.mean(window_losses))))
            window_losses = []
        if progress:
            progress(step, value)
        if step % checkpoint_every == 0 and step < config.train_steps:
            seconds = elapsed_before + time.perf_counter() - start_time
            snapshot = {"model": policy.state_dict(), "ema": ema.state_dict(), "optimizer": optimizer.state_dict(),
                        "scheduler": scheduler.state_dict(), "generator": generator.get_state(), "losses": losses,
                        "step": step, "seconds": seconds, "config": config.to_dict(),
                        "dataset_hash": windows.dataset_hash}
            atomic_write(state_path, lambda f: torch.save(snapshot, f))
    seconds = elapsed_before + time.perf_counter() - start_time
    who = np.bincount(demonstrator.numpy(), minlength=len(DEMONSTRATORS))
    record = {"steps": step, "seconds": seconds, "losses": [list(x) for x in losses], "examples": len(windows),
              "examples_per_demonstrator": {d: int(n) for d, n in zip(DEMONSTRATORS, who)},
              "training_tasks": list(windows.tasks), "init": str(init) if init else None}
    save_checkpoint(ema, out, dataset_hash=windows.dataset_hash, train_record=record)
    state_path.unlink(missing_ok=True)
    return TrainResult(losses[0][1], losses[-1][1], step, seconds, str(out), tuple(losses))
