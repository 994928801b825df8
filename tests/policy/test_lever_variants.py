"""bench levers: the variants are valid configs, one lever each, and a subset can be chosen."""
from __future__ import annotations

import pytest

from bench.levers import VARIANTS, select_variants
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.config import get_config


def test_every_variant_is_a_valid_config() -> None:
    for name, overrides in VARIANTS.items():
        config = get_config("default").with_(**overrides)
        for key, value in overrides.items():
            assert getattr(config, key) == value, (name, key)
    assert get_config("default").with_(**VARIANTS["std-position"]).action_representation == "position"
    assert get_config("default").with_(**VARIANTS["std-h16"]).horizon == 16
    # each new row differs from "std" in exactly one field
    assert get_config("default").with_(**VARIANTS["std-lownoise"]).low_noise_fraction == 0.5
    for name in ("std-position", "std-h16", "std-x0", "std-wide", "std-lownoise"):
        assert len(set(VARIANTS[name].items()) - set(VARIANTS["std"].items())) == 1, name


def test_select_variants() -> None:
    assert list(select_variants(None)) == list(VARIANTS)
    assert list(select_variants("all")) == list(VARIANTS)
    assert list(select_variants("std-position, std-h16,std-position")) == ["std-position", "std-h16"]
    with pytest.raises(ValidationError, match="unknown nope"):
        select_variants("std,nope")
    with pytest.raises(ValidationError, match="none given"):
        select_variants(" , ")
