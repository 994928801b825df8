"""The bundled policy ships with the package and works with no training step."""
from __future__ import annotations

import numpy as np
import torch

from demodiffusion_core.policy.bundled import bundled_checkpoint_path
from demodiffusion_core.policy.checkpoint import load_policy
from demodiffusion_core.rollout import features
from demodiffusion_core.sim.task import TaskEnv
from demodiffusion_core.sim.tasks import TASK_CLASSES, make_task


def test_bundled_policy_loads_and_knows_every_task_prompt() -> None:
    policy, meta = load_policy(bundled_checkpoint_path())
    assert meta["config"]["horizon"] == 10 and meta["config"]["action_dim"] == 8
    assert len(meta["dataset_hash"]) == 64 and meta["train"]["steps"] > 0
    losses = meta["train"]["losses"]
    assert losses[-1][1] < 0.5 * losses[0][1]  # it was trained
    # every task prompt is cached: sampling never needs the text encoder
    assert {cls.prompt for cls in TASK_CLASSES.values()} <= set(policy.prompt_embeddings)


def test_bundled_policy_samples_from_a_live_observation() -> None:
    policy, _ = load_policy(bundled_checkpoint_path())
    task = make_task("close_laptop")
    env = TaskEnv(task, task.nominal_layout())
    obs = env.reset()
    env.close()
    history = np.stack([features(obs)] * policy.config.n_obs_steps)
    chunk = policy.sample(history, task.prompt, generator=torch.Generator().manual_seed(0))
    assert chunk.shape == (1, 10, 8) and np.all(np.isfinite(chunk))
    assert np.all((chunk[..., 7] >= 0) & (chunk[..., 7] <= 1))
    # joint velocities within what the dataset's expert produced (the normalizer's range, with slack)
    lo = policy.action_normalizer.center - 1.5 * policy.action_normalizer.half_range
    hi = policy.action_normalizer.center + 1.5 * policy.action_normalizer.half_range
    assert np.all((chunk[0, :, :7] >= lo[:7]) & (chunk[0, :, :7] <= hi[:7]))
