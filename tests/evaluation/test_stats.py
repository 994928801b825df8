"""Interval estimates against independent references (scipy's binomial test, exact cases)."""
import numpy as np
import pytest
from scipy.stats import binomtest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.evaluation.stats import bootstrap_average, bootstrap_difference, wilson_interval


@pytest.mark.parametrize("k,n", [(0, 16), (3, 16), (8, 16), (16, 16), (40, 128)])
def test_wilson_matches_scipy(k, n):
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)


def test_wilson_rejects_impossible_counts():
    with pytest.raises(ValidationError, match="successes"):
        wilson_interval(5, 4)


def test_bootstrap_average_brackets_the_mean_and_collapses_without_variance():
    rng = np.random.default_rng(1)
    outcomes = {f"t{i}": list(rng.random(16) < p) for i, p in enumerate((0.2, 0.5, 0.9))}
    mean = np.mean([np.mean(v) for v in outcomes.values()])
    lo, hi = bootstrap_average(outcomes)
    assert lo < mean < hi
    assert bootstrap_average({"a": [True] * 16, "b": [False] * 16}) == (0.5, 0.5)


def test_paired_difference_of_identical_methods_is_exactly_zero():
    rng = np.random.default_rng(2)
    a = {f"t{i}": list(rng.random(16) < 0.5) for i in range(4)}
    assert bootstrap_difference(a, a) == (0.0, 0.0, 0.0)
    better = {t: [True] * 16 for t in a}
    diff, lo, hi = bootstrap_difference(better, a)
    assert 0 < lo <= diff <= hi


def test_difference_needs_the_same_scenes():
    with pytest.raises(ValidationError, match="same tasks and scenes"):
        bootstrap_difference({"a": [True]}, {"a": [True, False]})
