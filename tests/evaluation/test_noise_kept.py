"""The noise-kept decomposition: its two limits (a denoiser that removes nothing, one that
knows the draw), agreement with `bench fidelity`'s deviation, and the explicit draw."""
import copy

import numpy as np
import pytest
import torch
from torch import nn

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.evaluation.fidelity import measure_level
from demodiffusion_core.evaluation.noise_kept import kept_fraction, measure_noise_kept
from demodiffusion_core.refine import refine
from tests.policy.conftest import oracle_net, tiny_policy_with_chunks


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    _, policy, chunks = tiny_policy_with_chunks(tmp_path_factory.mktemp("noise-kept"))
    return policy, chunks


class _ZeroNet(nn.Module):
    """Predicts no noise at all: DDIM then returns x_k / sqrt(abar), the draw left in."""

    def forward(self, x, t, cond):
        return torch.zeros_like(x)


class _ShiftNet(nn.Module):
    """Removes nothing and moves every chunk by the same normalized offset (a pull)."""

    def forward(self, x, t, cond):
        return torch.full_like(x, -1.0)


def _with_net(policy, net):
    """The policy with another network, and DDIM's x0 clamp off (the toy chunks reach
    5.6 standard deviations, where the clamp would cut the draw it passes through)."""
    twin = copy.deepcopy(policy)
    twin.net = net
    twin.config = twin.config.with_(clip_sample=1e9)
    return twin


@pytest.mark.parametrize("k", [0.2, 0.4])
def test_a_denoiser_that_removes_nothing_keeps_all_of_the_draw(tiny, k) -> None:
    policy, chunks = tiny
    r = measure_noise_kept(_with_net(policy, _ZeroNet()), chunks, k, seeds=2)
    assert r.kept_fraction == pytest.approx(1.0, abs=1e-4)  # noise_scale is the sampler's own
    assert r.deviation_mm == pytest.approx(r.noise_mm, rel=1e-4) and r.noise_mm > 0.5
    assert r.rest_mm < 1e-3 * r.noise_mm
    assert r.pull_rms_mm ** 2 + r.draw_rms_mm ** 2 == pytest.approx(r.deviation_rms_mm ** 2, rel=1e-9)


def test_what_the_draws_share_is_told_from_what_each_draw_adds(tiny) -> None:
    policy, chunks = tiny
    # removing nothing: every displacement is the draw's own, nothing shared beyond sampling error
    r = measure_noise_kept(_with_net(policy, _ZeroNet()), chunks, 0.2, seeds=16)
    assert r.pull_rms_mm < 0.4 * r.draw_rms_mm
    # a prior that also shifts every chunk the same way: that shift is shared by the draws
    shifted = measure_noise_kept(_with_net(policy, _ShiftNet()), chunks, 0.2, seeds=16)
    assert shifted.pull_rms_mm > 2.0 * r.pull_rms_mm + 1.0
    assert shifted.draw_rms_mm == pytest.approx(r.draw_rms_mm, rel=0.2)


def test_a_denoiser_that_knows_the_draw_keeps_none_of_it(tiny) -> None:
    policy, chunks = tiny
    seeds, shape = 2, chunks.expert.shape[1:]
    eps = torch.randn((len(chunks) * seeds, *shape), generator=torch.Generator().manual_seed(0))
    r = measure_noise_kept(_with_net(policy, oracle_net(eps)), chunks, 0.2, seeds=seeds)
    assert r.deviation_mm < 1e-3 and abs(r.kept_fraction) < 1e-3 and r.noise_mm > 0.5


def test_the_deviation_is_bench_fidelitys_for_the_same_draws(tiny) -> None:
    policy, chunks = tiny
    for k in (0.2, 0.4):
        ours = measure_noise_kept(policy, chunks, k, seeds=3, seed=5)
        theirs = measure_level(policy, chunks, k, seeds=3, seed=5)
        assert ours.deviation_mm == pytest.approx(theirs.median_mm, rel=1e-9)
        assert 0.0 < ours.pull_mm and 0.0 < ours.draw_mm
        assert ours.pull_rms_mm ** 2 + ours.draw_rms_mm ** 2 == pytest.approx(ours.deviation_rms_mm ** 2, rel=1e-9)
        assert set(ours.per_task_kept_fraction) == {"toy"}


def test_an_explicit_draw_is_the_generators_draw(tiny) -> None:
    policy, chunks = tiny
    obs, a = chunks.obs[:4], chunks.expert[:4]
    drawn = refine(policy, obs, list(chunks.prompts[:4]), a, 0.4, torch.Generator().manual_seed(3))
    eps = torch.randn(a.shape, generator=torch.Generator().manual_seed(3)).numpy()
    np.testing.assert_array_equal(refine(policy, obs, list(chunks.prompts[:4]), a, 0.4, None, noise=eps), drawn)
    with pytest.raises(ValidationError, match=r"noise: shape \(4, 3, 8\)"):
        refine(policy, obs, list(chunks.prompts[:4]), a, 0.4, None, noise=eps[:, :3])
    with pytest.raises(ValidationError, match="draws 1"):
        refine(policy, obs, list(chunks.prompts[:4]), a, 0.4, None, draws=2, noise=eps)


def test_levels_without_a_noised_chunk_and_degenerate_input_are_refused(tiny) -> None:
    policy, chunks = tiny
    assert policy.noise_scale(0.0) == 0.0 and policy.noise_scale(1.0) == float("inf")
    assert 0.0 < policy.noise_scale(0.1) < policy.noise_scale(0.2) < policy.noise_scale(0.4)
    for k in (0.0, 1.0):
        with pytest.raises(ValidationError, match="expected 0 < round"):
            measure_noise_kept(policy, chunks, k)
    with pytest.raises(ValidationError, match="all zero"):
        kept_fraction(np.ones((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValidationError, match="expected two equal"):
        kept_fraction(np.ones((2, 3)), np.ones((3, 3)))
