"""bench.closed_loop_fidelity: refined episodes against the kinematic one, step by step."""
from __future__ import annotations

import numpy as np
import pytest

from bench.closed_loop_fidelity import _counts, path_deviation, run, summarize
from tests.policy.conftest import train_tiny_policy


def test_path_deviation_is_the_stepwise_distance_over_the_common_length() -> None:
    reference = np.zeros((5, 3))
    path = np.array([[0, 0, 0], [0.003, 0, 0], [0, 0.004, 0], [0, 0, 0], [0, 0, 0], [1, 1, 1]], float)
    np.testing.assert_allclose(path_deviation(path, reference), [0, 0.003, 0.004, 0, 0])
    s = summarize([path_deviation(path, reference), np.array([0.010])])
    assert s["median_mm"] == pytest.approx(1.5) and s["episode_max_median_mm"] == pytest.approx(7.0)  # max 4 and 10 mm
    assert s["p90_mm"] == pytest.approx(np.percentile([0, 3, 4, 0, 0, 10], 90))


def test_open_loop_counts_are_checked() -> None:
    assert _counts("8,1") == (8, 1)
    for bad in ("0", "8,x", ""):
        with pytest.raises(Exception, match="expected"):
            _counts(bad)


@pytest.mark.slow
def test_runs_every_open_loop_and_level_through_the_executor(tmp_path, monkeypatch) -> None:
    """Each refined episode is paired with the kinematic one of its scene and open loop: with
    a refinement that returns the retargeted chunk the deviation is exactly zero, and with a
    (tiny, arbitrary) policy's it is not."""
    _, policy = train_tiny_policy(tmp_path)
    monkeypatch.setattr("demodiffusion_core.policy.remote.open_policy", lambda checkpoint: policy)
    r = run(None, 1, 900000, (8, 1), tasks=("pick_bear",))
    assert r["episodes"] == 6 and set(r["open_loop"]) == {"8", "1"}
    for levels in r["open_loop"].values():
        assert set(levels) == {"0.2", "0.4"}
        for cell in levels.values():
            assert np.isfinite(cell["median_mm"]) and 0 <= cell["median_mm"] <= cell["p90_mm"]
            assert set(cell["per_task_median_mm"]) == {"pick_bear"}
    assert max(cell["p90_mm"] for levels in r["open_loop"].values() for cell in levels.values()) > 1.0
    monkeypatch.setattr("demodiffusion_core.rollout.refine", lambda policy, obs, prompt, retargeted, k, *a, **kw: retargeted)
    same = run(None, 1, 900000, (8, 1), tasks=("pick_bear",))
    assert all(cell["p90_mm"] == 0.0 and cell["episode_max_median_mm"] == 0.0
               for levels in same["open_loop"].values() for cell in levels.values())
