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


def test_draws_average_independent_refinements_in_one_batch(policy_and_data) -> None:
    """draws = N is the mean of N single-draw refinements of each chunk, the draws taking
    the noise in the order of one tiled batch (each chunk's draws side by side)."""
    policy, w = policy_and_data
    obs, chunks, prompts = w.obs[:3], w.actions[:3], ["reach the left target", "push", "reach the left target"]
    calls = count_network_calls(policy)
    mean = refine(policy, obs, prompts, chunks, 0.4, torch.Generator().manual_seed(3), draws=4)
    assert calls[0] == 4  # one batched call per remaining step, not one per draw
    tiled = refine(policy, np.repeat(obs, 4, axis=0), [p for p in prompts for _ in range(4)], np.repeat(chunks, 4, axis=0),
                   0.4, torch.Generator().manual_seed(3))
    np.testing.assert_allclose(mean, tiled.reshape(3, 4, *chunks.shape[1:]).mean(axis=1), rtol=0, atol=1e-12)
    # The draws differ, so the mean is not any one of them.
    assert np.abs(tiled.reshape(3, 4, *chunks.shape[1:])[:, 0] - mean).max() > 1e-6
    one = refine(policy, obs[0], "push", chunks[0], 0.4, torch.Generator().manual_seed(3), draws=4)
    assert one.shape == chunks[0].shape


def test_draws_keep_the_limits_and_the_single_draw(policy_and_data) -> None:
    policy, w = policy_and_data
    obs, chunk = w.obs[5], w.actions[5]
    np.testing.assert_array_equal(refine(policy, obs, "push", chunk, 0.0, draws=8), chunk)
    base = policy.sample(obs, "push", generator=torch.Generator().manual_seed(1))[0]
    np.testing.assert_array_equal(refine(policy, obs, "push", chunk, 1.0, torch.Generator().manual_seed(1), draws=8), base)
    np.testing.assert_array_equal(refine(policy, obs, "push", chunk, 0.2, torch.Generator().manual_seed(2), draws=1),
                                  refine(policy, obs, "push", chunk, 0.2, torch.Generator().manual_seed(2)))


@pytest.mark.parametrize("draws", [0, -1, 2.5, True, "4"])
def test_bad_draws(policy_and_data, draws) -> None:
    policy, w = policy_and_data
    with pytest.raises(ValidationError, match="draws"):
        refine(policy, w.obs[0], "push", w.actions[0], 0.2, draws=draws)
