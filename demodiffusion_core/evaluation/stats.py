"""Interval estimates for success rates (the statistics fixed in docs/protocol.md).

- One cell (a task, a method, n episodes, s successes): the Wilson score interval,
  which stays inside [0, 1] and behaves at 0 / n successes, unlike the normal one.
- An average over tasks, and the difference of two methods' averages on the same
  scenes: a percentile bootstrap that resamples each task's episodes (scenes) with
  replacement, the same draw for both methods of a difference (paired, since every
  method runs on the same scenes).
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from demodiffusion_core.errors import ValidationError

#: z of a two-sided 95 % interval.
Z95 = 1.959963984540054
#: Bootstrap resamples, and the seed of their generator (fixed: the intervals are
#: part of the reported result and must be reproducible).
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """(lo, hi) Wilson score interval of a binomial proportion."""
    if n < 1 or not 0 <= successes <= n:
        raise ValidationError(f"wilson_interval: {successes} successes of {n}, expected 0 <= successes <= n, n >= 1")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def _resampled_means(outcomes: Mapping[str, np.ndarray], rng_index: Mapping[str, np.ndarray]) -> np.ndarray:
    """(B,) average over tasks of each task's resampled success rate."""
    per_task = [np.asarray(outcomes[t], dtype=np.float64)[rng_index[t]].mean(axis=1) for t in outcomes]
    return np.mean(per_task, axis=0)


def _indices(counts: Mapping[str, int], resamples: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {t: rng.integers(0, n, size=(resamples, n)) for t, n in counts.items()}


def bootstrap_average(outcomes: Mapping[str, Sequence[bool]], resamples: int = BOOTSTRAP_RESAMPLES,
                      seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """95 % interval of the average over tasks of per-task success rates.

    Args:
        outcomes: task -> that task's episode outcomes (scene order).
    """
    if not outcomes or any(len(v) == 0 for v in outcomes.values()):
        raise ValidationError("bootstrap_average: expected at least one episode for every task")
    idx = _indices({t: len(v) for t, v in outcomes.items()}, resamples, seed)
    means = _resampled_means({t: np.asarray(v) for t, v in outcomes.items()}, idx)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def bootstrap_difference(a: Mapping[str, Sequence[bool]], b: Mapping[str, Sequence[bool]],
                         resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """(difference, lo, hi): average of a minus average of b over tasks, paired by scene.

    `a[t][i]` and `b[t][i]` must be the same scene i of task t.
    """
    if set(a) != set(b) or any(len(a[t]) != len(b[t]) or len(a[t]) == 0 for t in a):
        raise ValidationError("bootstrap_difference: expected the same tasks and scenes for both methods")
    idx = _indices({t: len(v) for t, v in a.items()}, resamples, seed)
    diff = (_resampled_means({t: np.asarray(v) for t, v in a.items()}, idx)
            - _resampled_means({t: np.asarray(b[t]) for t in a}, idx))
    point = float(np.mean([np.mean(a[t]) for t in a]) - np.mean([np.mean(b[t]) for t in a]))
    lo, hi = np.percentile(diff, [2.5, 97.5])
    return point, float(lo), float(hi)
