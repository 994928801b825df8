"""A causal keypoint filter for live tracking (teleoperation): it sees only the past.

The offline chain (`filtering.HandFilter`) looks at both sides of every frame and
runs a zero-phase filter, which cannot run live. `LiveHandFilter.update` takes one
frame at a time and, per keypoint:

1. **glitch rejection**: the keypoint is predicted from the last `window` frames by
   `filtering.trend_median` (each past sample carried to now along the window's
   median velocity). A plain one-sided median would lag a moving hand by half a
   window and reject legitimate motion (the defect the offline chain had at its
   ends); the trend median does not. A keypoint farther than `outlier_threshold_m`
   from the prediction is rejected. Until `min_history` valid past samples exist
   (start-up, or after the history emptied during a long rejection) everything is
   accepted, so a genuine jump is re-acquired within one window;
2. **gaps**: a missing or rejected keypoint holds its last filtered position for up to
   `max_gap_s`, then becomes invalid (NaN), never zero;
3. **smoothing**: a One-Euro filter (Casiez, Roussel and Vogel, CHI 2012): a
   first-order low-pass whose cutoff rises with the keypoint's filtered speed
   (`min_cutoff_hz + beta * speed`), so the hand at rest is steady and a fast hand
   is followed with little lag.

Units: metres, seconds; keypoints (21, 3) in the world frame, NaN where not seen.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from demodiffusion_core.checks import check_positive
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.hand.filtering import trend_median
from demodiffusion_core.types import NUM_KEYPOINTS


@dataclass(frozen=True)
class LiveFilterConfig:
    """Attributes:
    outlier_threshold_m: distance from the trend prediction beyond which a keypoint
        is a glitch (the offline default, 3 cm); 0 disables rejection.
    window: past frames the prediction uses.
    min_history: valid past samples needed before anything is rejected.
    max_gap_s: a missing keypoint holds its last value this long, then is invalid.
    min_cutoff_hz: One-Euro cutoff at rest.
    beta: One-Euro cutoff increase per m/s of speed (Hz per m/s).
    d_cutoff_hz: cutoff of the speed estimate.
    """

    outlier_threshold_m: float = 0.03
    window: int = 8
    min_history: int = 3
    max_gap_s: float = 0.5
    min_cutoff_hz: float = 1.0
    beta: float = 10.0
    d_cutoff_hz: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.outlier_threshold_m) and self.outlier_threshold_m >= 0):
            raise ValidationError(f"outlier_threshold_m: {self.outlier_threshold_m}, expected metres >= 0")
        if self.window < 2 or not 2 <= self.min_history <= self.window:
            raise ValidationError(f"window {self.window} / min_history {self.min_history}: expected 2 <= min_history <= window")
        for name in ("min_cutoff_hz", "d_cutoff_hz"):
            check_positive(name, getattr(self, name))
        if self.beta < 0 or self.max_gap_s < 0:
            raise ValidationError(f"beta {self.beta} / max_gap_s {self.max_gap_s}: expected >= 0")


@dataclass(frozen=True, eq=False)
class LiveFilterOutput:
    """One filtered frame.

    Attributes:
        keypoints: (21, 3) filtered keypoints, NaN where invalid.
        valid: (21,) bool.
        rejected: (21,) bool, glitches rejected in this frame.
        held: (21,) bool, keypoints holding their last value (missing now).
    """

    keypoints: np.ndarray
    valid: np.ndarray
    rejected: np.ndarray
    held: np.ndarray


def _alpha(cutoff_hz: np.ndarray, dt: float) -> np.ndarray:
    tau = 1.0 / (2 * np.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt)


class LiveHandFilter:
    """See the module docstring. One instance per tracked hand; not thread-safe."""

    def __init__(self, config: LiveFilterConfig | None = None) -> None:
        self.config = config or LiveFilterConfig()
        self._times: deque[float] = deque(maxlen=self.config.window)
        self._raw: deque[np.ndarray] = deque(maxlen=self.config.window)  # accepted raw samples, NaN otherwise
        self._out = np.full((NUM_KEYPOINTS, 3), np.nan)
        self._speed = np.zeros(NUM_KEYPOINTS)
        self._last_seen = np.full(NUM_KEYPOINTS, -np.inf)
        self._last_time: float | None = None

    def update(self, keypoints: np.ndarray, time: float) -> LiveFilterOutput:
        """Filter the frame captured at `time` (s, increasing); keypoints (21, 3), NaN = not seen."""
        x = np.array(keypoints, dtype=np.float64)
        if x.shape != (NUM_KEYPOINTS, 3):
            raise ValidationError(f"keypoints: shape {x.shape}, expected ({NUM_KEYPOINTS}, 3)")
        if self._last_time is not None and not time > self._last_time:
            raise ValidationError(f"time: {time} after {self._last_time}, expected increasing capture times")
        seen = np.isfinite(x).all(axis=1)
        rejected = self._glitches(x, seen, time)
        accepted = seen & ~rejected
        self._times.append(time)
        self._raw.append(np.where(accepted[:, None], x, np.nan))
        dt = time - self._last_time if self._last_time is not None else None
        self._smooth(x, accepted, dt)
        self._last_seen[accepted] = time
        self._last_time = time
        held = ~accepted & np.isfinite(self._out).all(axis=1) & (time - self._last_seen <= self.config.max_gap_s)
        valid = accepted | held
        self._out[~valid] = np.nan
        out = self._out.copy()
        return LiveFilterOutput(out, valid, rejected, held)

    def _glitches(self, x: np.ndarray, seen: np.ndarray, time: float) -> np.ndarray:
        c = self.config
        if c.outlier_threshold_m == 0 or len(self._raw) < c.min_history:
            return np.zeros(NUM_KEYPOINTS, bool)
        past = np.stack(self._raw)  # (W, 21, 3)
        history = np.isfinite(past).all(axis=2).sum(axis=0)  # (21,)
        # frame offsets of the past samples relative to now, in nominal frames
        period = (time - self._times[0]) / len(self._times) if time > self._times[0] else 1.0
        offsets = (np.asarray(self._times) - time) / period
        predicted = trend_median(np.moveaxis(past, 0, -1), offsets)  # (21, 3)
        distance = np.linalg.norm(x - predicted, axis=1)
        return seen & (history >= c.min_history) & (distance > c.outlier_threshold_m)

    def _smooth(self, x: np.ndarray, accepted: np.ndarray, dt: float | None) -> None:
        c = self.config
        fresh = accepted & ~np.isfinite(self._out).all(axis=1)
        self._out[fresh] = x[fresh]
        self._speed[fresh] = 0.0
        update = accepted & ~fresh
        if dt is None or not update.any():
            return
        speed = np.linalg.norm(x[update] - self._out[update], axis=1) / dt
        self._speed[update] += _alpha(np.full(update.sum(), c.d_cutoff_hz), dt) * (speed - self._speed[update])
        a = _alpha(c.min_cutoff_hz + c.beta * self._speed[update], dt)
        self._out[update] += a[:, None] * (x[update] - self._out[update])
