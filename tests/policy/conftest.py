"""A small dataset in the sim dataset's on-disk format, and a fast prompt encoder.

The dataset is synthetic but structured: the expert's joint velocities drive the arm
toward a target given in the object state, so a policy can learn it.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from demodiffusion_core.policy.text import EMBED_DIM


class HashingEncoder:
    """Test double for the sentence encoder: a deterministic unit vector per prompt."""

    def encode(self, prompts):
        out = []
        for p in prompts:
            seed = int.from_bytes(hashlib.sha256(p.encode()).digest()[:8], "little")
            v = np.random.default_rng(seed).normal(size=EMBED_DIM)
            out.append(v / np.linalg.norm(v))
        return np.asarray(out, dtype=np.float32).reshape(-1, EMBED_DIM)


def tiny_config(param: str):
    """A test config from a fixture parameter "NAME" or "NAME+REPRESENTATION" (e.g.
    "tiny+position": the tiny config modelling position chunks)."""
    from demodiffusion_core.policy.config import get_config

    name, _, representation = param.partition("+")
    config = get_config(name)
    return config.with_(action_representation=representation) if representation else config


def train_tiny_policy(root: Path):
    """A 20-step tiny policy trained on the toy dataset under `root` (fast; its outputs
    are arbitrary): (checkpoint path, policy with the hashing prompt encoder)."""
    import torch

    from demodiffusion_core.policy.checkpoint import load_policy
    from demodiffusion_core.policy.config import get_config
    from demodiffusion_core.policy.train import train

    torch.set_num_threads(1)
    ckpt = root / "tiny.ckpt"
    train(get_config("tiny").with_(train_steps=20), write_dataset(root / "dataset"), ckpt, encoder=HashingEncoder())
    policy, _ = load_policy(ckpt)
    policy._encoder = HashingEncoder()  # the task prompts are not in this toy policy's cache
    return ckpt, policy


def tiny_policy_with_chunks(root: Path):
    """`train_tiny_policy` and the re-plan chunks of its own toy episodes, 8 actions per
    re-plan (`evaluation.fidelity.chunks_from_episodes`): (checkpoint, policy, chunks)."""
    from demodiffusion_core.evaluation.fidelity import chunks_from_episodes
    from demodiffusion_core.sim.dataset import load_episode

    ckpt, policy = train_tiny_policy(root)
    episodes = [load_episode(f) for f in sorted((root / "dataset" / "episodes").glob("*.npz"))]
    c = policy.config
    return ckpt, policy, chunks_from_episodes(episodes, c.horizon, c.n_obs_steps, 8)


def oracle_net(eps):
    """A denoising network that predicts the noise draw exactly (it is given the draws,
    (N, H, 8), in the order they are made): DDIM then returns the chunk it was given."""
    from torch import nn

    class OracleNet(nn.Module):
        def forward(self, x, t, cond):
            return eps[: len(x)]

    return OracleNet()


def write_dataset(root: Path, episodes: int = 6, steps: int = 30, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    (root / "episodes").mkdir(parents=True)
    entries = []
    for e in range(episodes):
        prompt = ["reach the left target", "reach the right target"][e % 2]
        goal = rng.uniform(-1, 1, 7)
        q = np.zeros((steps, 7))
        actions = np.zeros((steps, 8))
        for t in range(steps):
            v = np.clip(2.0 * (goal - q[t]), -1.5, 1.5)
            actions[t, :7] = v
            actions[t, 7] = float(t > steps // 2)
            if t + 1 < steps:
                q[t + 1] = q[t] + v / 15
        tcp = np.tile(np.eye(4), (steps, 1, 1))
        tcp[:, :3, 3] = q[:, :3] * 0.1 + [0.5, 0, 0.3]
        obj = np.zeros((steps, 11))
        obj[:, :7] = goal
        name = f"toy-{e:06d}.npz"
        np.savez_compressed(root / "episodes" / name, q=q, dq=np.zeros_like(q), gripper_opening=1 - actions[:, 7],
                            tcp_pose=tcp, object_state=obj, actions=actions, executed_actions=actions,
                            timestamps=np.arange(steps) / 15, rate_hz=15.0, task="toy", prompt=prompt, seed=e,
                            layout="{}", distractors=0, action_noise_std=0.0, format_version=1)
        entries.append({"file": f"episodes/{name}", "task": "toy", "seed": e, "steps": steps})
    (root / "manifest.json").write_text(json.dumps({"format": "demodiffusion-sim-dataset", "format_version": 1, "episodes": entries}))
    return root


@pytest.fixture(scope="session")
def toy_dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("dataset"))


@pytest.fixture(scope="session")
def encoder() -> HashingEncoder:
    return HashingEncoder()


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    """Training in tests runs on one thread: with other work on both cores, two
    threads spin against each other (10x slower, measured here)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
