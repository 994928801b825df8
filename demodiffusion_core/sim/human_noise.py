"""Tracking statistics of a hand trajectory: what the capture model is sized from.

`tracking_statistics` measures, on any (T, 21, 3) keypoint trajectory, the numbers the
synthetic human's capture model (`sim.human.HumanDemoParams`) is sized from, so the
same function measures the authors' real release demo and our synthetic demos:

- glitches: a keypoint farther than `GLITCH_THRESHOLD_M` (3 cm) from its 1 s running
  trend median (`hand.filtering.trend_median`, the rule the cleaning chain rejects
  outliers with) is "off"; a frame with any keypoint off is a glitch frame; runs of
  glitch frames (closer than 1 s merged) are bursts. Reported: the fraction of glitch
  frames, the bursts (count, seconds), inside bursts the fraction of keypoints off per
  frame and how often a keypoint off stays off the next frame, and the distance of the
  off keypoints from the trend (median, 90th percentile).
- noise outside glitches, on the frames with no keypoint off: the standard deviation
  of each of the 20 bone lengths over those frames (bone-length jitter: a tracked hand's
  bones should not change length, so this is tracking noise, independent between
  keypoints), and the standard deviation of the keypoints' second differences per axis
  (frame-to-frame jitter; motion included, identical for real and synthetic demos).

Measured on the release demo (`demodiffusion_core/data/closelaptop_righthand_3d_keypoints.npy`,
282 frames at 15 Hz) by

    .venv/bin/python -c "import json, numpy as np; from demodiffusion_core.sim.human_noise import \\
    tracking_statistics; print(json.dumps(tracking_statistics(np.load( \\
    'demodiffusion_core/data/closelaptop_righthand_3d_keypoints.npy'), 15.0).to_dict(), indent=1))"

gives (`RELEASE_STATISTICS`): 190 frames without any keypoint off; bone-length std 0.5-4.5
mm per bone, median 1.8 mm; second-difference std 1.73 mm per axis; one glitch burst
of 97 frames (6.5 s, 34 % of the frames); in it 25 % of the keypoints are off in a
frame, a keypoint off stays off the next frame with probability 0.51, and the off
keypoints are 44 mm (median) / 66 mm (90th percentile) from the trend.

Units: metres in, millimetres and seconds in the statistics.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.hand.filtering import trend_median
from demodiffusion_core.sim.hand_model import CHAINS

#: A keypoint this far (m) from its running trend median is off (a glitch).
GLITCH_THRESHOLD_M = 0.03
#: Running window of that median, seconds (15 frames at 15 Hz).
GLITCH_WINDOW_S = 1.0

#: The 20 bones as (parent, child) keypoint pairs.
BONES = tuple((c[i], c[i + 1]) for c in CHAINS for i in range(4))


@dataclass(frozen=True)
class TrackingStatistics:
    """Statistics of one tracked hand trajectory (see the module docstring).

    Attributes:
        frames: T.
        clean_frames: frames with no keypoint off.
        bone_std_mm: (20,) std of each bone's length over the clean frames, mm.
        bone_std_median_mm: median of `bone_std_mm`.
        jitter_mm: std of the keypoints' second differences per axis over runs of
            three clean frames, mm.
        glitch_frame_fraction: fraction of frames with a keypoint off.
        bursts: number of glitch bursts.
        burst_seconds: mean burst duration, s (0 without bursts).
        off_fraction_in_bursts: fraction of keypoints off per frame inside bursts.
        off_persistence: probability that a keypoint off is off the next frame too.
        off_error_median_mm, off_error_p90_mm: distance of off keypoints from the trend.
    """

    frames: int
    clean_frames: int
    bone_std_mm: tuple[float, ...]
    bone_std_median_mm: float
    jitter_mm: float
    glitch_frame_fraction: float
    bursts: int
    burst_seconds: float
    off_fraction_in_bursts: float
    off_persistence: float
    off_error_median_mm: float
    off_error_p90_mm: float

    def to_dict(self) -> dict:
        return asdict(self)


def _runs(mask: np.ndarray, merge: int) -> list[tuple[int, int]]:
    """[start, end) runs of True, runs separated by fewer than `merge` False merged."""
    runs: list[list[int]] = []
    for i in np.flatnonzero(mask):
        if runs and i - runs[-1][1] < merge:
            runs[-1][1] = i + 1
        else:
            runs.append([int(i), int(i) + 1])
    return [(a, b) for a, b in runs]


def tracking_statistics(keypoints: np.ndarray, rate_hz: float) -> TrackingStatistics:
    """Measure glitches and noise of a (T, 21, 3) keypoint trajectory (NaN = missing).

    Raises:
        ValidationError: wrong shape, a rate <= 0, or fewer than 16 frames.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (21, 3):
        raise ValidationError(f"keypoints: shape {kp.shape}, expected (T, 21, 3)")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValidationError(f"rate_hz: {rate_hz!r}, expected a rate > 0")
    window = max(3, int(round(GLITCH_WINDOW_S * rate_hz)) | 1)
    if len(kp) < window + 1:
        raise ValidationError(f"keypoints: {len(kp)} frames, expected at least {window + 1}")
    half = window // 2
    padded = np.pad(kp, ((half, half), (0, 0), (0, 0)), constant_values=np.nan)
    views = np.lib.stride_tricks.sliding_window_view(padded, window, axis=0)
    trend = trend_median(views, np.arange(-half, half + 1))
    dist = np.linalg.norm(kp - trend, axis=-1)  # NaN where missing
    off = np.nan_to_num(dist, nan=0.0) > GLITCH_THRESHOLD_M
    glitch = off.any(axis=1)
    clean = ~glitch & np.all(np.isfinite(kp), axis=(1, 2))

    lengths = np.stack([np.linalg.norm(kp[:, a] - kp[:, b], axis=-1) for a, b in BONES], axis=1)
    bone_std = lengths[clean].std(axis=0) * 1000 if clean.sum() > 1 else np.full(len(BONES), np.nan)
    triple = clean[2:] & clean[1:-1] & clean[:-2]
    second = (kp[2:] - 2 * kp[1:-1] + kp[:-2])[triple]
    jitter = float(second.std() * 1000) if len(second) else float("nan")

    bursts = _runs(glitch, merge=int(round(rate_hz)))
    inside = np.zeros(len(kp), dtype=bool)
    for a, b in bursts:
        inside[a:b] = True
    off_in = off[inside]
    stay = (off[1:] & off[:-1] & inside[1:, None] & inside[:-1, None]).sum()
    was = (off[:-1] & inside[1:, None] & inside[:-1, None]).sum()
    errors = dist[off]
    return TrackingStatistics(
        frames=len(kp), clean_frames=int(clean.sum()),
        bone_std_mm=tuple(float(v) for v in bone_std), bone_std_median_mm=float(np.median(bone_std)),
        jitter_mm=jitter, glitch_frame_fraction=float(glitch.mean()), bursts=len(bursts),
        burst_seconds=float(np.mean([b - a for a, b in bursts]) / rate_hz) if bursts else 0.0,
        off_fraction_in_bursts=float(off_in.mean()) if len(off_in) else 0.0,
        off_persistence=float(stay / was) if was else 0.0,
        off_error_median_mm=float(np.median(errors) * 1000) if len(errors) else 0.0,
        off_error_p90_mm=float(np.percentile(errors, 90) * 1000) if len(errors) else 0.0,
    )
