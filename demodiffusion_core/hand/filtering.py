"""Temporal filtering of keypoints and handling of gaps (invalid keypoints).

- `reject_outliers` marks keypoints that jump away from their running trend median
  (`trend_median`: neighbours carried along the window's median velocity) as invalid
  (the real release demo has single-frame triangulation glitches of 6-8 cm).
- `fill_gaps` interpolates short runs of invalid keypoints linearly and reports every
  run; long runs stay invalid. Nothing is ever filled with zeros.
- `ema` is the authors' exponential moving average (alpha 0.1), kept for fidelity. It
  delays the trajectory by about (1 - alpha) / alpha frames.
- `zero_phase` is the default: a 2nd-order Butterworth low-pass run forward and
  backward (scipy `sosfiltfilt`), which removes jitter without delay.

Filters run separately on every contiguous valid stretch of every keypoint.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import signal

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.types import SMOOTHINGS, HandTrajectory, RetargetParams


@dataclass(frozen=True)
class Gap:
    """A run of invalid frames of one keypoint: frames [start, stop)."""

    keypoint: int
    start: int
    stop: int
    filled: bool

    @property
    def length(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class GapReport:
    """Every gap found, and which were interpolated."""

    gaps: tuple[Gap, ...]

    @property
    def filled(self) -> tuple[Gap, ...]:
        return tuple(g for g in self.gaps if g.filled)

    @property
    def unfilled(self) -> tuple[Gap, ...]:
        return tuple(g for g in self.gaps if not g.filled)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the runs of True in a 1-D bool array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def fill_gaps(traj: HandTrajectory, max_gap_frames: int) -> tuple[HandTrajectory, GapReport]:
    """Linearly interpolate interior gaps of at most `max_gap_frames` frames.

    Gaps at the start or end of the trajectory, and longer gaps, are reported and
    left invalid. Filled entries become valid with confidence 0.

    Returns:
        The new trajectory and the report of all gaps.
    """
    if max_gap_frames < 0:
        raise ValidationError(f"max_gap_frames: {max_gap_frames}, expected >= 0")
    kp = traj.keypoints.copy()
    valid = traj.valid.copy()
    conf = traj.confidence.copy()
    t = np.arange(traj.num_frames)
    gaps: list[Gap] = []
    for j in range(kp.shape[1]):
        for start, stop in _runs(~traj.valid[:, j]):
            interior = start > 0 and stop < traj.num_frames
            fill = interior and stop - start <= max_gap_frames
            gaps.append(Gap(j, start, stop, fill))
            if fill:
                for c in range(3):
                    kp[start:stop, j, c] = np.interp(t[start:stop], [start - 1, stop], kp[[start - 1, stop], j, c])
                valid[start:stop, j] = True
                conf[start:stop, j] = 0.0
    return traj.replace(keypoints=kp, valid=valid, confidence=conf), GapReport(tuple(gaps))


def trend_median(window_points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The robust estimate of a keypoint at the frame a window is anchored on.

    Each neighbour x_{t+s} is carried to frame t along the window's robust velocity v
    (the median of its frame-to-frame differences): x_{t+s} - s v; the median of those
    is the estimate. On steady motion every neighbour lands on x_t, so a window that
    sees one side only (the ends of a trajectory, or a live filter that has only the
    past) does not lag behind the hand; a glitch moves neither the median difference
    nor the median itself.

    Args:
        window_points: (..., W) samples of one coordinate at frames t + offsets
            (NaN where invalid), last axis ordered like `offsets`.
        offsets: (W,) increasing frame offsets s relative to t (integers).

    Returns:
        (...,) the estimate (NaN where fewer than one valid sample).
    """
    offsets = np.asarray(offsets, dtype=np.float64)
    steps = np.diff(window_points, axis=-1) / np.diff(offsets)
    with warnings.catch_warnings():  # all-NaN windows (long gaps) give NaN, as wanted
        warnings.simplefilter("ignore", RuntimeWarning)
        velocity = np.nanmedian(steps, axis=-1)
        velocity = np.where(np.isfinite(velocity), velocity, 0.0)
        return np.nanmedian(window_points - offsets * velocity[..., None], axis=-1)


def reject_outliers(
    traj: HandTrajectory, threshold_m: float, window: int = 15
) -> tuple[HandTrajectory, np.ndarray]:
    """Mark keypoints farther than `threshold_m` from their running trend median invalid.

    Args:
        traj: the trajectory.
        threshold_m: distance in metres from the window's robust estimate (centred
            window, `trend_median`) beyond which a keypoint is an outlier; 0 disables.
        window: odd number of frames of the running window.

    Returns:
        The trajectory with outliers invalid, and the (T, 21) bool mask of outliers.

    In the first and last half-window the window sees one side only. A plain median
    there lags the hand by up to half a window: a hand moving at 0.13 m/s (well below
    a person's pace) had its first two and last frames rejected, and the robot started
    18 mm off. The trend median carries every neighbour along the window's median
    velocity, so steady motion at the ends passes and a glitch still stands out.
    """
    if threshold_m < 0 or window < 1 or window % 2 == 0:
        raise ValidationError(f"outlier threshold {threshold_m} m / window {window}: expected >= 0 and an odd window")
    outliers = np.zeros_like(traj.valid)
    if threshold_m == 0 or traj.num_frames < window:
        return traj, outliers
    half = window // 2
    # NaN padding: at the ends the estimate uses real neighbours only (edge padding would
    # let a glitch on the first frame outvote them).
    padded = np.pad(traj.keypoints, ((half, half), (0, 0), (0, 0)), mode="constant", constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, window, axis=0)  # (T, 21, 3, window)
    estimate = trend_median(windows, np.arange(-half, half + 1))
    distance = np.linalg.norm(traj.keypoints - estimate, axis=-1)
    outliers = traj.valid & (distance > threshold_m)
    if not outliers.any():
        return traj, outliers
    return traj.replace(valid=traj.valid & ~outliers), outliers


def _per_segment(traj: HandTrajectory, fn: Callable[[np.ndarray], np.ndarray]) -> HandTrajectory:
    """Apply `fn` ((L, 3) -> (L, 3)) to every valid stretch of every keypoint."""
    out = traj.keypoints.copy()
    for j in range(out.shape[1]):
        for start, stop in _runs(traj.valid[:, j]):
            out[start:stop, j] = fn(out[start:stop, j])
    return traj.replace(keypoints=out)


def ema(traj: HandTrajectory, alpha: float = 0.1) -> HandTrajectory:
    """The authors' filter: y_0 = x_0, y_t = alpha x_t + (1 - alpha) y_{t-1}."""
    if not 0 < alpha <= 1:
        raise ValidationError(f"alpha: {alpha}, expected a number in (0, 1]")
    b, a = [alpha], [1.0, alpha - 1.0]

    def run(x: np.ndarray) -> np.ndarray:
        y, _ = signal.lfilter(b, a, x, axis=0, zi=(1.0 - alpha) * x[:1])
        return y

    return _per_segment(traj, run)


def zero_phase(traj: HandTrajectory, cutoff_hz: float = 3.0, order: int = 2) -> HandTrajectory:
    """Forward-backward Butterworth low-pass: no delay, no phase distortion.

    Stretches shorter than 3 frames are left as they are. A cutoff at or above the
    Nyquist frequency returns the trajectory unchanged.
    """
    nyquist = traj.rate_hz / 2
    if cutoff_hz <= 0:
        raise ValidationError(f"cutoff_hz: {cutoff_hz}, expected > 0")
    if cutoff_hz >= nyquist:
        return traj
    sos = signal.butter(order, cutoff_hz / nyquist, output="sos")
    default_pad = 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum()))

    def run(x: np.ndarray) -> np.ndarray:
        if len(x) < 3:
            return x
        return signal.sosfiltfilt(sos, x, axis=0, padlen=min(default_pad, len(x) - 1))

    return _per_segment(traj, run)


def smooth(traj: HandTrajectory, method: str, *, ema_alpha: float = 0.1, cutoff_hz: float = 3.0) -> HandTrajectory:
    """Dispatch on the filter name: "none", "ema" or "zero-phase"."""
    if method == "none":
        return traj
    if method == "ema":
        return ema(traj, ema_alpha)
    if method == "zero-phase":
        return zero_phase(traj, cutoff_hz)
    raise ValidationError(f"smoothing: {method!r}, expected none, ema or zero-phase")


_DEFAULTS = RetargetParams()


@dataclass(frozen=True)
class HandFilter:
    """The cleaning chain every tracked hand goes through, in order: glitch rejection
    (running median), gap interpolation, smoothing. Retargeting and capture share it.

    Defaults are the retargeting's (`RetargetParams`).

    Attributes:
        outlier_threshold_m: keypoints this far from their running median become
            invalid; 0 disables.
        outlier_window: odd number of frames of the running median.
        max_gap_s: invalid runs up to this long are interpolated.
        smoothing: "none", "ema" or "zero-phase".
        cutoff_hz: cutoff of the zero-phase low-pass.
        ema_alpha: weight of the new sample in the EMA.
    """

    outlier_threshold_m: float = _DEFAULTS.outlier_threshold
    outlier_window: int = _DEFAULTS.outlier_window
    max_gap_s: float = _DEFAULTS.max_gap_s
    smoothing: str = _DEFAULTS.smoothing
    cutoff_hz: float = _DEFAULTS.cutoff_hz
    ema_alpha: float = _DEFAULTS.ema_alpha

    def __post_init__(self) -> None:
        if self.smoothing not in SMOOTHINGS:
            raise ValidationError(f"smoothing: {self.smoothing!r}, expected one of {', '.join(SMOOTHINGS)}")
        if not (np.isfinite(self.max_gap_s) and self.max_gap_s >= 0):
            raise ValidationError(f"max_gap_s: {self.max_gap_s!r}, expected seconds >= 0")

    @classmethod
    def of(cls, params: RetargetParams) -> "HandFilter":
        """The filter a retargeting with `params` applies."""
        return cls(params.outlier_threshold, params.outlier_window, params.max_gap_s, params.smoothing,
                   params.cutoff_hz, params.ema_alpha)

    def clean(self, traj: HandTrajectory) -> tuple[HandTrajectory, np.ndarray, GapReport]:
        """(filtered trajectory, (T, 21) bool outliers rejected, the gaps found)."""
        cleaned, outliers = reject_outliers(traj, self.outlier_threshold_m, self.outlier_window)
        filled, gaps = fill_gaps(cleaned, int(round(self.max_gap_s * traj.rate_hz)))
        return smooth(filled, self.smoothing, ema_alpha=self.ema_alpha, cutoff_hz=self.cutoff_hz), outliers, gaps

    def apply(self, traj: HandTrajectory) -> tuple[HandTrajectory, dict]:
        """The filtered trajectory and a JSON-ready account of what changed."""
        smoothed, outliers, gaps = self.clean(traj)
        return smoothed, {
            "smoothing": self.smoothing,
            "cutoff_hz": self.cutoff_hz,
            "outliers_rejected": int(outliers.sum()),
            "gaps_filled": len(gaps.filled),
            "keypoints_filled": int(sum(g.length for g in gaps.filled)),
            "gaps_left_invalid": len(gaps.unfilled),
        }
