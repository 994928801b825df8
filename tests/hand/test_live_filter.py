"""The causal live filter against synthetic ground truth: steady motion passes from the
first frame on (no one-sided-median lag), glitches are caught, gaps are held then
invalid, jitter is reduced, and the output never depends on the future."""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.hand.live_filter import LiveFilterConfig, LiveHandFilter

RATE = 15.0


def _moving(speed: float, n: int = 45) -> np.ndarray:
    direction = np.array([2.0, -1.0, 0.5]) / np.linalg.norm([2.0, -1.0, 0.5])
    base = 0.4 + 0.01 * np.arange(21)[:, None] * np.array([1.0, 0.5, 0.2])
    return base[None] + speed * (np.arange(n) / RATE)[:, None, None] * direction


def _run(kp: np.ndarray, config: LiveFilterConfig | None = None):
    f = LiveHandFilter(config)
    return [f.update(frame, t / RATE) for t, frame in enumerate(kp)]


@pytest.mark.parametrize("speed", [0.13, 0.5, 1.0])
def test_steady_motion_is_never_rejected(speed):
    """A plain median of the last 8 frames lags 3.5 frames: at 0.13 m/s that is 30 mm,
    the 3 cm threshold, and faster hands would be rejected on every frame."""
    out = _run(_moving(speed))
    assert not any(o.rejected.any() for o in out)
    assert all(o.valid.all() for o in out)


def test_lag_on_a_moving_hand_is_small():
    kp = _moving(0.3)
    out = _run(kp)
    err = [np.linalg.norm(o.keypoints - k, axis=1).max() for o, k in zip(out[15:], kp[15:])]
    assert max(err) < 0.012  # measured 9 mm at 0.3 m/s (the hand travels 20 mm a frame)


@pytest.mark.parametrize("frame", [5, 20, 44])
def test_single_frame_glitches_are_rejected_and_held(frame):
    kp = _moving(0.13)
    kp[frame, 0] += [0.0, 0.06, 0.0]
    out = _run(kp)
    rejected = {(t, j) for t, o in enumerate(out) for j in np.flatnonzero(o.rejected)}
    assert rejected == {(frame, 0)}
    assert out[frame].held[0] and out[frame].valid[0]
    assert np.linalg.norm(out[frame].keypoints[0] - kp[frame, 0] + [0.0, 0.06, 0.0]) < 0.02


def test_gaps_hold_up_to_max_gap_then_become_invalid():
    kp = _moving(0.1, n=40)
    kp[10:30, 4] = np.nan  # 20 frames = 1.33 s
    out = _run(kp, LiveFilterConfig(max_gap_s=0.5))
    for t in range(10, 30):
        age = (t - 9) / RATE
        assert out[t].valid[4] == (age <= 0.5 + 1e-9), t
        if not out[t].valid[4]:
            assert np.isnan(out[t].keypoints[4]).all()  # never zero
    assert out[30].valid[4] and not out[30].rejected[4]  # re-acquired at once (fresh start)


def test_jitter_at_rest_is_reduced():
    rng = np.random.default_rng(0)
    truth = _moving(0.0, n=150)
    noisy = truth + rng.normal(0.0, 0.003, truth.shape)
    out = _run(noisy)
    raw = np.std(noisy[30:, :, 0] - truth[30:, :, 0])
    filt = np.std(np.stack([o.keypoints for o in out[30:]])[:, :, 0] - truth[30:, :, 0])
    assert filt < 0.6 * raw  # measured 0.53 (One-Euro defaults: 1 Hz at rest, +10 Hz per m/s)


def test_causal_the_past_output_ignores_the_future():
    kp = _moving(0.2, n=30)
    other = kp.copy()
    other[20:] += 0.05
    a, b = _run(kp), _run(other)
    for t in range(20):
        np.testing.assert_array_equal(a[t].keypoints, b[t].keypoints)


def test_a_real_jump_is_reacquired_within_a_window():
    kp = _moving(0.0, n=40)
    kp[15:] += [0.15, 0.0, 0.0]  # the hand really moved (tracking re-acquired elsewhere)
    out = _run(kp)
    accepted_again = next(t for t in range(15, 40) if not out[t].rejected[0])
    assert accepted_again - 15 <= LiveFilterConfig().window


def test_bad_input_is_refused():
    f = LiveHandFilter()
    with pytest.raises(ValidationError, match="keypoints"):
        f.update(np.zeros((20, 3)), 0.0)
    f.update(np.zeros((21, 3)), 1.0)
    with pytest.raises(ValidationError, match="increasing"):
        f.update(np.zeros((21, 3)), 1.0)
