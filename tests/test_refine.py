"""refine: equation (2) on top of the policy's sampler, and its limits."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.data import load_windows
from demodiffusion_core.policy.train import train
from demodiffusion_core.refine import refine
from tests.policy.conftest import HashingEncoder, tiny_config, write_dataset


@pytest.fixture(scope="module", params=["tiny", "tiny-flow", "tiny+position"])
def policy_and_data(request, tmp_path_factory):
    import torch

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("refine")
    data = write_dataset(root / "data")
    train(tiny_config(request.param).with_(train_steps=30), data, root / "p.ckpt", encoder=HashingEncoder())
    from demodiffusion_core.policy.checkpoint import load_policy

    policy, _ = load_policy(root / "p.ckpt")
    return policy, load_windows(data, policy.config.horizon, policy.config.n_obs_steps)


def count_network_calls(policy) -> list[int]:
    calls = [0]
    policy.net.register_forward_hook(lambda *_: calls.__setitem__(0, calls[0] + 1))
    return calls


def test_limits(policy_and_data) -> None:
    policy, w = policy_and_data
    obs, chunk = w.obs[5], w.actions[5]
    np.testing.assert_array_equal(refine(policy, obs, "reach the left target", chunk, 0.0), chunk)
    base = policy.sample(obs, "reach the left target", generator=torch.Generator().manual_seed(1))[0]
    full = refine(policy, obs, "reach the left target", chunk, 1.0, torch.Generator().manual_seed(1))
    np.testing.assert_array_equal(full, base)


@pytest.mark.parametrize("k, expected", [(0.2, 2), (0.4, 4), (1.0, 10)])
def test_runs_only_the_remaining_steps(policy_and_data, k, expected) -> None:
    policy, w = policy_and_data
    calls = count_network_calls(policy)
    refine(policy, w.obs[:3], "reach the left target", w.actions[:3], k, torch.Generator().manual_seed(0))
    assert calls[0] == expected  # round(S k) of S = 10 steps, one batched call each


def test_small_noise_stays_close_to_the_retargeted_chunk(policy_and_data) -> None:
    policy, w = policy_and_data
    chunk = w.actions[:8]
    near = refine(policy, w.obs[:8], "reach the left target", chunk, 0.1, torch.Generator().manual_seed(0))
    far = refine(policy, w.obs[:8], "reach the left target", chunk, 1.0, torch.Generator().manual_seed(0))
    assert np.abs(near - chunk).mean() < np.abs(far - chunk).mean()


@pytest.mark.parametrize("k", [-0.1, 1.5, float("nan")])
def test_bad_noise_level(policy_and_data, k) -> None:
    policy, w = policy_and_data
    with pytest.raises(ValidationError, match="noise_level"):
        refine(policy, w.obs[0], "reach the left target", w.actions[0], k)


def test_bad_chunks(policy_and_data) -> None:
    policy, w = policy_and_data
    with pytest.raises(ValidationError, match="retargeted: shape"):
        refine(policy, w.obs[0], "reach the left target", np.zeros((9, 8)), 0.2)
    bad = w.actions[0].copy()
    bad[3, 2] = np.inf
    with pytest.raises(ValidationError, match="non-finite"):
        refine(policy, w.obs[0], "reach the left target", bad, 0.2)
