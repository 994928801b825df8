"""The bundled policy ships with the package and works with no training step."""
from __future__ import annotations

import numpy as np
import torch

from demodiffusion_core.policy.bundled import bundled_checkpoint_path
from demodiffusion_core.policy.checkpoint import load_policy
from demodiffusion_core.robot.model import PandaModel
from demodiffusion_core.rollout import features
from demodiffusion_core.sim.task import TaskEnv
from demodiffusion_core.sim.tasks import TASK_CLASSES, make_task


def test_bundled_policy_is_a_generalist_that_never_saw_the_paper_tasks() -> None:
    policy, meta = load_policy(bundled_checkpoint_path())
    assert meta["config"]["horizon"] == 10 and meta["config"]["action_dim"] == 8
    assert len(meta["dataset_hash"]) == 64 and meta["train"]["steps"] > 0
    losses = meta["train"]["losses"]
    assert losses[-1][1] < 0.5 * losses[0][1]  # it was trained
    # held out: no paper task, and no paper prompt among the cached (training) prompts
    training_tasks = set(meta["train"]["training_tasks"])
    assert len(training_tasks) >= 40 and not training_tasks & set(TASK_CLASSES)
    assert not {cls.prompt for cls in TASK_CLASSES.values()} & set(policy.prompt_embeddings)


def test_bundled_policy_samples_from_a_live_observation() -> None:
    policy, _ = load_policy(bundled_checkpoint_path())
    task = make_task("close_laptop")
    env = TaskEnv(task, task.nominal_layout())
    obs = env.reset()
    env.close()
    history = np.stack([features(obs)] * policy.config.n_obs_steps)
    # an unseen prompt is encoded on first use by the offline text encoder
    assert task.prompt not in policy.prompt_embeddings
    chunk = policy.sample(history, task.prompt, generator=torch.Generator().manual_seed(0))
    assert task.prompt in policy.prompt_embeddings
    assert chunk.shape == (1, 10, 8) and np.all(np.isfinite(chunk))
    assert np.all((chunk[..., 7] >= 0) & (chunk[..., 7] <= 1))
    # DDIM's clamp keeps the chunk within clip_sample scales of the action statistics, and
    # the joint velocities within the Panda's URDF limits (2.175 / 2.61 rad/s)
    n = policy.action_normalizer
    clip = policy.config.clip_sample
    assert np.all(np.abs(chunk[0, :, :7] - n.center[:7]) <= clip * n.half_range[:7] + 1e-9)
    assert np.all(np.abs(chunk[0, :, :7]) <= PandaModel().limits.velocity)
