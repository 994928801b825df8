"""The policy's internal chunk representation (velocity or position) and its conversion pair."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.action_space import (
    CONTROL_DT,
    from_model_space,
    positions_to_velocities,
    to_model_space,
    velocities_to_positions,
)
from demodiffusion_core.policy.config import LEGACY_FIELDS, PolicyConfig, get_config
from demodiffusion_core.policy.data import load_windows
from demodiffusion_core.policy.normalizer import Normalizer
from demodiffusion_core.robot.actions import DROID_RATE_HZ, integrate
from demodiffusion_core.types import ActionChunk


def _chunks(shape=(5, 10), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = rng.normal(0, 0.3, (*shape, 8))
    v[..., 7] = rng.uniform(0, 1, shape)
    return v


def test_positions_are_the_running_sum_of_velocities_times_dt() -> None:
    v = _chunks()
    p = velocities_to_positions(v)
    ref = np.zeros_like(v[..., :7])  # an explicit loop, not cumsum
    for b in range(v.shape[0]):
        acc = np.zeros(7)
        for i in range(v.shape[1]):
            acc = acc + v[b, i, :7] * (1 / 15)
            ref[b, i] = acc
    np.testing.assert_allclose(p[..., :7], ref, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(p[..., 7], v[..., 7])
    assert CONTROL_DT == pytest.approx(1 / DROID_RATE_HZ) and DROID_RATE_HZ == 15.0


def test_positions_match_the_executors_integration() -> None:
    """p_i is the configuration `robot.actions.integrate` reaches after i + 1 actions, minus q0."""
    v = _chunks((1, 10))[0]
    q0 = np.random.default_rng(1).uniform(-1, 1, 7)
    q = integrate(q0, ActionChunk(v, DROID_RATE_HZ))
    np.testing.assert_allclose(velocities_to_positions(v)[:, :7], q[1:] - q0, rtol=0, atol=1e-13)


def test_velocities_are_the_differences_and_the_pair_inverts() -> None:
    v = _chunks((3, 16))
    p = velocities_to_positions(v)
    ref = np.diff(np.concatenate([np.zeros((3, 1, 7)), p[..., :7]], axis=1), axis=1) * 15.0
    back = positions_to_velocities(p)
    np.testing.assert_allclose(back[..., :7], ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back, v, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(back[..., 7], v[..., 7])
    # also for a single (H, 8) chunk and any dt
    np.testing.assert_allclose(positions_to_velocities(velocities_to_positions(v[0], 0.1), 0.1), v[0], atol=1e-12)


def test_model_space_dispatch_and_bad_input() -> None:
    v = _chunks()
    np.testing.assert_array_equal(to_model_space(v, "velocity"), v)
    np.testing.assert_array_equal(from_model_space(v, "velocity"), v)
    np.testing.assert_allclose(from_model_space(to_model_space(v, "position"), "position"), v, atol=1e-12)
    with pytest.raises(ValidationError, match="action_representation"):
        to_model_space(v, "acceleration")
    with pytest.raises(ValidationError, match="expected \\(\\.\\.\\., H, 8\\)"):
        velocities_to_positions(np.zeros((10, 7)))
    with pytest.raises(ValidationError, match="action_representation"):
        get_config("tiny").with_(action_representation="torque")


def test_old_checkpoints_load_as_velocity_policies() -> None:
    assert LEGACY_FIELDS["action_representation"] == "velocity"
    legacy = {k: v for k, v in get_config("default").to_dict().items() if k != "action_representation"}
    assert PolicyConfig.from_dict(legacy).action_representation == "velocity"
    assert get_config("default").action_representation == "velocity"


@pytest.fixture(scope="module")
def position_policy(toy_dataset, encoder, tmp_path_factory):
    from demodiffusion_core.policy.checkpoint import load_policy
    from demodiffusion_core.policy.train import train

    out = tmp_path_factory.mktemp("pos") / "pos.ckpt"
    train(get_config("tiny").with_(train_steps=20, action_representation="position"), toy_dataset, out, encoder=encoder)
    policy, _ = load_policy(out)
    return policy


def test_position_policy_normalizes_position_chunks(position_policy, toy_dataset) -> None:
    """Its statistics are those of the displacement chunks, and it still speaks velocity."""
    c = position_policy.config
    assert c.action_representation == "position"
    w = load_windows(toy_dataset, c.horizon, c.n_obs_steps)
    ref = Normalizer.fit(velocities_to_positions(w.actions).reshape(-1, 8), c.action_normalization)
    np.testing.assert_allclose(position_policy.action_normalizer.center, ref.center, rtol=0, atol=1e-12)
    np.testing.assert_allclose(position_policy.action_normalizer.half_range, ref.half_range, rtol=0, atol=1e-12)
    velocity_stats = Normalizer.fit(w.actions.reshape(-1, 8), c.action_normalization)
    assert not np.allclose(velocity_stats.half_range[:7], ref.half_range[:7])
    np.testing.assert_allclose(position_policy.normalize_actions(w.actions[:4]),
                               ref.normalize(velocities_to_positions(w.actions[:4])), atol=1e-12)
    out = position_policy.sample(w.obs[:2], "reach the left target", generator=torch.Generator().manual_seed(0))
    assert out.shape == (2, c.horizon, 8) and np.all((out[..., 7] >= 0) & (out[..., 7] <= 1))


def test_sample_converts_in_and_out_of_the_position_representation(position_policy, toy_dataset, monkeypatch) -> None:
    """With a denoiser that returns the noised-free chunk it was given, a refinement
    returns the input velocity chunk: positions in, differences out, one path."""
    c = position_policy.config
    w = load_windows(toy_dataset, c.horizon, c.n_obs_steps)
    seen = []

    def identity(eps, a, n, cond):
        seen.append(a.double().numpy())
        return a

    monkeypatch.setattr(position_policy, "_denoise", identity)
    init = w.actions[20:23]
    out = position_policy.sample(w.obs[20:23], "reach the left target", init_actions=init, noise_level=0.5,
                                 generator=torch.Generator().manual_seed(0))
    positions = np.concatenate([np.cumsum(init[..., :7], axis=1) / 15.0, init[..., 7:]], axis=-1)
    np.testing.assert_allclose(seen[0], position_policy.action_normalizer.normalize(positions), atol=1e-5)
    np.testing.assert_allclose(out, init, atol=1e-5)
