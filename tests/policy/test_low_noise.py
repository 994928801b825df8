"""The low-noise lever (`PolicyConfig.low_noise_fraction`): which DDPM timesteps a
training batch is drawn at."""
from __future__ import annotations

import pytest
import torch

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.config import PolicyConfig, get_config
from demodiffusion_core.policy.schedules import training_timesteps

T = 100


def _draw(fraction: float, n: int = 40000, seed: int = 3) -> torch.Tensor:
    return training_timesteps(T, n, fraction, torch.Generator().manual_seed(seed))


def test_zero_fraction_draws_exactly_what_uniform_sampling_drew() -> None:
    # the bundled recipe (fraction 0) must consume the generator as before the field
    g = torch.Generator().manual_seed(11)
    assert torch.equal(_draw(0.0, 512, 11), torch.randint(0, T, (512,), generator=g))
    t = _draw(0.0)
    assert int(t.min()) == 0 and int(t.max()) == T - 1
    assert abs(float((t < T // 2).float().mean()) - 0.5) < 0.02


@pytest.mark.parametrize("fraction", [0.25, 0.5, 0.8])
def test_fraction_weights_the_lower_half(fraction: float) -> None:
    t = _draw(fraction)
    assert t.dtype == torch.int64 and int(t.min()) >= 0 and int(t.max()) <= T - 1
    lower = float((t < T // 2).float().mean())
    # (1 + f) / 2 of the batch in the lower half; binomial sd < 0.0025 at n = 40000
    assert abs(lower - (1 + fraction) / 2) < 0.01
    # within each half the draw stays uniform
    counts = torch.bincount(t, minlength=T).float()
    low, high = counts[: T // 2], counts[T // 2:]
    assert float(low.std() / low.mean()) < 0.1 and float(high.std() / high.mean()) < 0.2
    assert float(low.mean() / high.mean()) == pytest.approx((1 + fraction) / (1 - fraction), rel=0.06)


def test_fraction_one_draws_only_the_lower_half() -> None:
    t = _draw(1.0)
    assert int(t.max()) == T // 2 - 1 and int(t.min()) == 0


def test_config_checks_and_round_trips_the_fraction() -> None:
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValidationError, match="low_noise_fraction"):
            PolicyConfig(low_noise_fraction=bad)
    with pytest.raises(ValidationError, match="DDIM training only"):
        get_config("default-flow").with_(low_noise_fraction=0.5)
    config = get_config("default-lownoise")
    assert config.low_noise_fraction == 0.5
    assert PolicyConfig.from_dict(config.to_dict()) == config
    # a checkpoint written before the field trained with uniform timesteps
    legacy = config.to_dict()
    del legacy["low_noise_fraction"]
    assert PolicyConfig.from_dict(legacy).low_noise_fraction == 0.0
    # the lever changes that one field of the default recipe
    changed = {k for k, v in config.to_dict().items() if get_config("default").to_dict()[k] != v}
    assert changed == {"name", "low_noise_fraction"}
