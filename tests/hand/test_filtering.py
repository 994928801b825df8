"""Keypoint filters and gap handling, against hand-written references and synthetic
ground truth (plus the real release demo for shapes)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.hand.filtering import (
    Gap,
    GapReport,
    ema,
    fill_gaps,
    reject_outliers,
    smooth,
    zero_phase,
)
from demodiffusion_core.hand.io import load_release_npy
from demodiffusion_core.types import HandTrajectory, RetargetParams

RATE = 15.0


def _traj(kp: np.ndarray, rate: float = RATE) -> HandTrajectory:
    return HandTrajectory.from_keypoints(kp, rate_hz=rate)


def _sine_kp(n: int, freq_hz: float = 0.5, amp: float = 0.05, rate: float = RATE) -> np.ndarray:
    """A smooth synthetic hand: every coordinate a sine with its own phase, around 0.4 m."""
    t = np.arange(n) / rate
    phase = np.arange(21)[None, :, None] * 0.3 + np.arange(3)[None, None, :] * 1.1
    return 0.4 + amp * np.sin(2 * np.pi * freq_hz * t[:, None, None] + phase)


def _ramp_kp(n: int, slope: float = 0.002) -> np.ndarray:
    """Every keypoint moves along x at `slope` metres per frame."""
    kp = np.full((n, 21, 3), 0.3)
    kp[:, :, 0] = 0.1 + slope * np.arange(n)[:, None]
    return kp


def _ema_reference(x: np.ndarray, alpha: float) -> np.ndarray:
    y = np.empty_like(x)
    y[0] = x[0]
    for t in range(1, len(x)):
        y[t] = alpha * x[t] + (1 - alpha) * y[t - 1]
    return y


def _delay(x: np.ndarray, y: np.ndarray, max_lag: int) -> int:
    """Lag (frames) at which y best matches x, by cross-correlation: y[t] ~ x[t - lag]."""
    x = x - x.mean()
    y = y - y.mean()
    lags = np.arange(-max_lag, max_lag + 1)
    n = len(x)
    scores = [np.dot(x[max_lag:n - max_lag], y[max_lag + lag:n - max_lag + lag]) for lag in lags]
    return int(lags[int(np.argmax(scores))])


# --- ema -----------------------------------------------------------------------------

@pytest.mark.parametrize("alpha", [0.1, 0.37, 1.0])
def test_ema_matches_hand_written_loop(alpha):
    rng = np.random.default_rng(3)
    kp = rng.normal(0.4, 0.1, size=(60, 21, 3))
    out = ema(_traj(kp), alpha)
    expected = _ema_reference(kp, alpha)
    np.testing.assert_allclose(out.keypoints, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.keypoints[0], kp[0], rtol=1e-15)  # y0 = x0, no pull towards zero


def test_ema_default_alpha_is_the_authors():
    kp = np.random.default_rng(4).normal(0.4, 0.1, size=(30, 21, 3))
    np.testing.assert_allclose(ema(_traj(kp)).keypoints, _ema_reference(kp, 0.1), atol=1e-12)


@pytest.mark.parametrize("alpha", [0.0, -0.1, 1.5])
def test_ema_rejects_bad_alpha(alpha):
    with pytest.raises(ValidationError, match="alpha"):
        ema(_traj(_ramp_kp(10)), alpha)


@pytest.mark.parametrize("alpha", [0.1, 0.25])
def test_ema_lags_a_ramp(alpha):
    slope = 0.002
    kp = _ramp_kp(200, slope)
    out = ema(_traj(kp), alpha)
    lag_frames = (kp[:, 0, 0] - out.keypoints[:, 0, 0]) / slope
    expected = (1 - alpha) / alpha
    np.testing.assert_allclose(lag_frames[-50:], expected, rtol=1e-3)
    assert lag_frames[-1] > 0.5 * expected  # it really trails, not just wiggles


def test_zero_phase_follows_a_ramp_without_lag():
    kp = _ramp_kp(200)
    out = zero_phase(_traj(kp), cutoff_hz=3.0)
    np.testing.assert_allclose(out.keypoints[10:-10], kp[10:-10], rtol=0, atol=1e-6)
    np.testing.assert_allclose(out.keypoints, kp, rtol=0, atol=1e-4)  # ends too, loosely


def test_zero_phase_has_no_delay_on_a_sine_but_ema_does():
    kp = _sine_kp(180, freq_hz=0.5)
    traj = _traj(kp)
    x = kp[:, 8, 0]
    zp = zero_phase(traj, cutoff_hz=3.0).keypoints[:, 8, 0]
    em = ema(traj, 0.1).keypoints[:, 8, 0]
    assert _delay(x, zp, 10) == 0
    assert _delay(x, em, 10) >= 3  # the EMA's phase lag at 0.5 Hz is several frames


def test_zero_phase_has_no_delay_on_a_step_but_ema_does():
    n = 120
    kp = np.full((n, 21, 3), 0.3)
    kp[60:, :, 2] = 0.4  # a 10 cm step at frame 60
    traj = _traj(kp)
    dx = np.diff(kp[:, 4, 2])
    dz = np.diff(zero_phase(traj, cutoff_hz=3.0).keypoints[:, 4, 2])
    de = np.diff(ema(traj, 0.1).keypoints[:, 4, 2])
    assert _delay(dx, dz, 15) == 0
    assert _delay(dx, de, 15) >= 0 and np.argmax(np.abs(dz)) == np.argmax(np.abs(dx))
    # zero-phase is symmetric about the step: half-way crossed exactly at the step
    z = zero_phase(traj, cutoff_hz=3.0).keypoints[:, 4, 2]
    np.testing.assert_allclose(z[59] + z[60], 0.7, atol=1e-6)
    # the EMA is still well short of the new level 3 frames after the step
    assert ema(traj, 0.1).keypoints[63, 4, 2] < 0.35


def test_zero_phase_attenuates_white_noise():
    rng = np.random.default_rng(5)
    clean = _sine_kp(150, freq_hz=0.5)
    noisy = clean + rng.normal(0.0, 0.005, size=clean.shape)
    out = zero_phase(_traj(noisy), cutoff_hz=3.0)

    def rms(a):
        return float(np.sqrt(np.mean(a ** 2)))

    before = rms(noisy - clean)
    after = rms(out.keypoints - clean)
    assert after < 0.7 * before
    # and it keeps the motion: the 0.5 Hz signal's amplitude survives
    assert rms(out.keypoints - 0.4) > 0.9 * rms(clean - 0.4)


def test_zero_phase_cutoff_at_or_above_nyquist_is_identity():
    kp = np.random.default_rng(6).normal(0.4, 0.05, size=(40, 21, 3))
    traj = _traj(kp)
    np.testing.assert_array_equal(zero_phase(traj, cutoff_hz=7.5).keypoints, kp)
    np.testing.assert_array_equal(zero_phase(traj, cutoff_hz=100.0).keypoints, kp)
    with pytest.raises(ValidationError, match="cutoff_hz"):
        zero_phase(traj, cutoff_hz=0.0)


# --- filters and invalid entries -----------------------------------------------------

def _gappy_traj() -> tuple[HandTrajectory, np.ndarray]:
    """Keypoint 8 has two valid stretches ([0, 30) constant, [40, 80) a sine) split by
    an invalid gap [30, 40); keypoint 3 a 2-frame stretch [50, 52) between gaps."""
    n = 80
    kp = _sine_kp(n, freq_hz=0.7)
    kp[:30, 8] = 0.2
    kp[30:40, 8] = np.nan
    kp[:50, 3] = np.nan
    kp[52:, 3] = np.nan
    return _traj(kp), kp


@pytest.mark.parametrize("name", ["ema", "zero-phase"])
def test_filters_keep_invalid_nan_and_do_not_bleed_across_gaps(name):
    traj, kp = _gappy_traj()
    out = smooth(traj, name, ema_alpha=0.2, cutoff_hz=2.0)
    np.testing.assert_array_equal(out.valid, traj.valid)
    assert np.isnan(out.keypoints[~traj.valid]).all()
    assert np.isfinite(out.keypoints[traj.valid]).all()
    # the constant stretch before the gap stays exactly constant: nothing from the
    # stretch after the gap leaks into it
    np.testing.assert_allclose(out.keypoints[:30, 8], 0.2, rtol=0, atol=1e-12)
    # the stretch after the gap is filtered as if it were a trajectory of its own
    alone = smooth(_traj(kp[40:]), name, ema_alpha=0.2, cutoff_hz=2.0)
    np.testing.assert_allclose(out.keypoints[40:, 8], alone.keypoints[:, 8], rtol=0, atol=1e-12)
    # and it was really filtered (not passed through)
    assert np.abs(out.keypoints[40:, 8] - kp[40:, 8]).max() > 1e-4


def test_zero_phase_leaves_very_short_stretches_alone():
    traj, kp = _gappy_traj()
    out = zero_phase(traj, cutoff_hz=2.0)
    np.testing.assert_array_equal(out.keypoints[50:52, 3], kp[50:52, 3])


def test_ema_restarts_after_a_gap():
    traj, kp = _gappy_traj()
    out = ema(traj, 0.1)
    np.testing.assert_allclose(out.keypoints[40, 8], kp[40, 8], rtol=1e-15)  # y0 = x0 per stretch
    np.testing.assert_allclose(out.keypoints[50, 3], kp[50, 3], rtol=1e-15)


def test_filters_do_not_change_other_fields():
    traj, _ = _gappy_traj()
    for out in (ema(traj), zero_phase(traj)):
        np.testing.assert_array_equal(out.timestamps, traj.timestamps)
        np.testing.assert_array_equal(out.confidence, traj.confidence)
        assert out.rate_hz == traj.rate_hz and out.handedness == traj.handedness


def test_smooth_dispatch():
    traj, _ = _gappy_traj()
    assert smooth(traj, "none") is traj
    np.testing.assert_array_equal(smooth(traj, "ema", ema_alpha=0.3).keypoints, ema(traj, 0.3).keypoints)
    np.testing.assert_array_equal(
        smooth(traj, "zero-phase", cutoff_hz=2.5).keypoints, zero_phase(traj, 2.5).keypoints
    )
    with pytest.raises(ValidationError, match="smoothing"):
        smooth(traj, "zero_phase")


# --- fill_gaps -----------------------------------------------------------------------

def _gap_fixture():
    n = 60
    t = np.arange(n)
    # a curved motion, far from zero, so linear interpolation is not trivially exact
    kp = 0.5 + 0.1 * np.sin(t[:, None, None] / 5.0 + np.arange(21)[None, :, None] + np.arange(3) * 0.7)
    holes = {
        3: [(10, 13)],            # 3 frames, interior: filled
        4: [(20, 30)],            # 10 frames: too long
        5: [(0, 2)],              # at the start
        6: [(58, 60)],            # at the end
        7: [(30, 35), (40, 41)],  # exactly max_gap_frames, and a single frame: both filled
    }
    gappy = kp.copy()
    for j, runs in holes.items():
        for a, b in runs:
            gappy[a:b, j] = np.nan
    return kp, gappy, holes


def _linear(kp: np.ndarray, j: int, a: int, b: int) -> np.ndarray:
    v0, v1 = kp[a - 1, j], kp[b, j]
    frac = (np.arange(a, b) - (a - 1)) / (b - (a - 1))
    return v0 + frac[:, None] * (v1 - v0)


def test_fill_gaps_fills_short_interior_gaps_linearly_and_exactly():
    kp, gappy, _ = _gap_fixture()
    traj = _traj(gappy)
    out, _ = fill_gaps(traj, max_gap_frames=5)
    for j, a, b in [(3, 10, 13), (7, 30, 35), (7, 40, 41)]:
        np.testing.assert_allclose(out.keypoints[a:b, j], _linear(kp, j, a, b), rtol=0, atol=1e-12)
        assert out.valid[a:b, j].all()
        np.testing.assert_array_equal(out.confidence[a:b, j], 0.0)  # filled, not measured
    # everything that was valid is untouched
    np.testing.assert_array_equal(out.keypoints[traj.valid], gappy[traj.valid])
    np.testing.assert_array_equal(out.confidence[traj.valid], 1.0)


def test_fill_gaps_leaves_long_and_edge_gaps_invalid():
    _, gappy, _ = _gap_fixture()
    out, _ = fill_gaps(_traj(gappy), max_gap_frames=5)
    for j, a, b in [(4, 20, 30), (5, 0, 2), (6, 58, 60)]:
        assert not out.valid[a:b, j].any()
        assert np.isnan(out.keypoints[a:b, j]).all()
    assert (~out.valid).sum() == 10 + 2 + 2


def test_fill_gaps_reports_every_gap():
    _, gappy, _ = _gap_fixture()
    _, report = fill_gaps(_traj(gappy), max_gap_frames=5)
    assert isinstance(report, GapReport)
    expected = {
        Gap(3, 10, 13, True), Gap(4, 20, 30, False), Gap(5, 0, 2, False),
        Gap(6, 58, 60, False), Gap(7, 30, 35, True), Gap(7, 40, 41, True),
    }
    assert set(report.gaps) == expected
    assert len(report.gaps) == len(expected)
    assert set(report.filled) == {g for g in expected if g.filled}
    assert set(report.unfilled) == {g for g in expected if not g.filled}
    assert {g.length for g in report.unfilled} == {10, 2}


def test_fill_gaps_never_fills_with_zeros():
    _, gappy, _ = _gap_fixture()
    out, _ = fill_gaps(_traj(gappy), max_gap_frames=100)
    assert not np.any(out.keypoints == 0.0)
    assert np.nanmin(out.keypoints) > 0.3
    # even with an unlimited gap length the edge gaps stay NaN, never 0
    assert np.isnan(out.keypoints[0:2, 5]).all() and np.isnan(out.keypoints[58:60, 6]).all()
    assert out.valid[20:30, 4].all()


def test_fill_gaps_zero_max_fills_nothing():
    _, gappy, _ = _gap_fixture()
    traj = _traj(gappy)
    out, report = fill_gaps(traj, max_gap_frames=0)
    np.testing.assert_array_equal(out.valid, traj.valid)
    assert report.filled == () and len(report.unfilled) == 6


def test_fill_gaps_does_not_modify_input_and_rejects_negative():
    _, gappy, _ = _gap_fixture()
    traj = _traj(gappy)
    before = traj.keypoints.copy()
    fill_gaps(traj, max_gap_frames=5)
    np.testing.assert_array_equal(traj.keypoints, before)
    with pytest.raises(ValidationError, match="max_gap_frames"):
        fill_gaps(traj, max_gap_frames=-1)


def test_fill_gaps_on_real_demo_finds_nothing(real_demo_path: Path):
    traj, _ = load_release_npy(real_demo_path)
    out, report = fill_gaps(traj, max_gap_frames=7)
    assert report.gaps == ()
    np.testing.assert_array_equal(out.keypoints, traj.keypoints)


# --- reject_outliers -----------------------------------------------------------------

def _smooth_hand(amp: float = 0.05) -> np.ndarray:
    """A plausible smooth motion: `amp` metres amplitude at 0.3 Hz, 15 Hz, 8 s."""
    return _sine_kp(120, freq_hz=0.3, amp=amp)


def test_reject_outliers_fast_hand_is_left_alone_ends_included():
    """A fast hand (10 cm at 0.3 Hz, up to 0.19 m/s per axis): no false positive,
    not even in the one-sided windows at the ends."""
    _, mask = reject_outliers(_traj(_smooth_hand(amp=0.1)), threshold_m=0.03, window=9)
    assert not mask.any()


def _steady_hand(speed_m_s: float, n: int = 45) -> np.ndarray:
    """Every keypoint moves in a straight line at `speed_m_s` (a 3-D diagonal), 15 Hz."""
    direction = np.array([2.0, -1.0, 0.5]) / np.linalg.norm([2.0, -1.0, 0.5])
    t = np.arange(n) / RATE
    return _sine_kp(1, amp=0.0) + speed_m_s * t[:, None, None] * direction


@pytest.mark.parametrize("speed", [0.13, 0.3, 0.6])
def test_reject_outliers_passes_legitimate_motion_at_both_ends(speed):
    """The defect of the one-sided running median: at 0.13 m/s (slower than a person's
    pace) a plain median of the first half-window lags the hand by ~3.5 frames = 30 mm,
    so the first and last frames were rejected with the default 3 cm / 15 frames and
    the robot started off the demo. Steady motion must pass up to fast speeds."""
    defaults = RetargetParams()
    kp = _steady_hand(speed)
    _, mask = reject_outliers(_traj(kp), defaults.outlier_threshold, defaults.outlier_window)
    assert not mask.any(), np.flatnonzero(mask.any(axis=1))


@pytest.mark.parametrize("frame", [0, 1, 43, 44])
def test_reject_outliers_still_catches_glitches_at_the_ends_of_moving_hand(frame):
    defaults = RetargetParams()
    kp = _steady_hand(0.13)
    kp[frame, 0] += np.array([0.0, 0.06, 0.0])  # a 6 cm triangulation glitch of the wrist
    _, mask = reject_outliers(_traj(kp), defaults.outlier_threshold, defaults.outlier_window)
    assert {tuple(ij) for ij in np.argwhere(mask)} == {(frame, 0)}


def test_retargeted_start_pose_of_a_moving_hand_is_the_hands_first_pose():
    """The robot starts at the IK of the first retargeted pose: with the ends no longer
    rejected, that pose is the hand's own first frame (it was 18 mm off)."""
    from demodiffusion_core.hand.filtering import HandFilter

    kp = _steady_hand(0.13)
    cleaned, outliers, _ = HandFilter(smoothing="none").clean(_traj(kp))
    assert not outliers.any()
    np.testing.assert_allclose(cleaned.keypoints[0], kp[0], atol=1e-12)


def test_reject_outliers_leaves_a_smooth_trajectory_alone():
    traj = _traj(_smooth_hand())
    out, mask = reject_outliers(traj, threshold_m=0.03, window=9)
    assert mask.shape == (120, 21) and mask.dtype == bool
    assert not mask.any()
    np.testing.assert_array_equal(out.valid, traj.valid)
    np.testing.assert_array_equal(out.keypoints, traj.keypoints)


@pytest.mark.parametrize("frame", [1, 50, 118])
def test_reject_outliers_flags_a_single_frame_spike(frame):
    kp = _smooth_hand()
    kp[frame, 8] += np.array([0.1, 0.0, 0.0])  # a 10 cm triangulation glitch
    traj = _traj(kp)
    out, mask = reject_outliers(traj, threshold_m=0.03, window=9)
    assert {tuple(ij) for ij in np.argwhere(mask)} == {(frame, 8)}
    assert not out.valid[frame, 8]
    assert np.isnan(out.keypoints[frame, 8]).all()
    assert out.valid.sum() == 120 * 21 - 1
    keep = out.valid
    np.testing.assert_array_equal(out.keypoints[keep], kp[keep])


@pytest.mark.parametrize("frame", [0, 119])
def test_reject_outliers_flags_a_spike_on_the_first_or_last_frame(frame):
    # A glitch on the very first frame matters most: the robot starts at the IK of the
    # first retargeted pose. A slower hand (5 cm) keeps one-sided windows honest.
    kp = _smooth_hand(amp=0.05)
    assert not reject_outliers(_traj(kp), threshold_m=0.03, window=9)[1].any()
    kp[frame, 8] += np.array([0.1, 0.0, 0.0])
    out, mask = reject_outliers(_traj(kp), threshold_m=0.03, window=9)
    assert {tuple(ij) for ij in np.argwhere(mask)} == {(frame, 8)}
    assert np.isnan(out.keypoints[frame, 8]).all()


def test_reject_outliers_spike_next_to_a_gap():
    kp = _smooth_hand(amp=0.05)
    kp[40:43, 4] = np.nan
    kp[44, 4] += np.array([0.0, 0.0, -0.1])
    _, mask = reject_outliers(_traj(kp), threshold_m=0.03, window=9)
    assert {tuple(ij) for ij in np.argwhere(mask)} == {(44, 4)}


def test_reject_outliers_threshold_zero_disables():
    kp = _smooth_hand()
    kp[50, 8] += 0.5
    traj = _traj(kp)
    out, mask = reject_outliers(traj, threshold_m=0.0, window=9)
    assert mask.shape == (120, 21) and not mask.any()
    np.testing.assert_array_equal(out.valid, traj.valid)
    np.testing.assert_array_equal(out.keypoints, kp)


@pytest.mark.parametrize("threshold, window", [(-0.01, 9), (0.03, 0), (0.03, 8)])
def test_reject_outliers_rejects_bad_arguments(threshold, window):
    with pytest.raises(ValidationError):
        reject_outliers(_traj(_smooth_hand()), threshold, window)


def test_reject_outliers_on_real_demo(real_demo_path: Path):
    traj, _ = load_release_npy(real_demo_path)
    out, mask = reject_outliers(traj, threshold_m=0.03, window=9)
    assert mask.shape == (282, 21) and mask.dtype == bool
    assert not np.any(mask & ~traj.valid)
    np.testing.assert_array_equal(out.valid, traj.valid & ~mask)
    assert np.isnan(out.keypoints[mask]).all()
    np.testing.assert_array_equal(out.keypoints[~mask], traj.keypoints[~mask])
    # a looser threshold never flags more
    _, loose = reject_outliers(traj, threshold_m=0.08, window=9)
    assert not np.any(loose & ~mask)


def test_retargeting_and_capture_share_one_cleaning_chain(real_demo_path) -> None:
    """HandFilter.of(params) is exactly what `retarget` applies before building poses."""
    from demodiffusion_core.hand.filtering import HandFilter
    from demodiffusion_core.hand.io import load_release_npy
    from demodiffusion_core.retarget.gripper import retarget
    from demodiffusion_core.types import RetargetParams

    hand, _ = load_release_npy(real_demo_path)
    params = RetargetParams(smoothing="ema")
    filtered, outliers, _ = HandFilter.of(params).clean(hand)
    retargeted, report = retarget(hand, params)
    np.testing.assert_allclose(retargeted.tcp_poses[:, :3, 3], filtered.keypoints[:, 0], atol=1e-12)
    assert report.outlier_frames == tuple(int(i) for i in np.flatnonzero(outliers.any(axis=1)))
    assert outliers.any()  # the release demo's wrist glitches (frames ~100-200)
