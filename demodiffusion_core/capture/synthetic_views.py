"""A synthetic per-view hand estimator: true 3D keypoints projected into a rig, corrupted.

Every camera projects the true keypoints (with its distortion), then each detection is,
independently: dropped (not reported), an outlier (shifted by 40-120 px in a random
direction, as when a detector confuses fingers), or correct (Gaussian pixel noise).
Keypoints behind a camera or outside its image are not seen at all. Confidences are
drawn from the same range for correct and outlier detections, so they carry no hint
of which is which (a real detector is often confidently wrong).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demodiffusion_core.capture.keypoints2d import Keypoints2D
from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.types import NUM_KEYPOINTS


@dataclass(frozen=True)
class ViewCorruption:
    """How the synthetic estimator corrupts its detections.

    Attributes:
        noise_px: standard deviation of the Gaussian pixel noise per coordinate, pixels.
        outlier_rate: probability that a visible detection is an outlier.
        outlier_shift_px: (min, max) length of an outlier's shift, pixels, drawn
            uniformly, in a uniformly random direction.
        dropout_rate: probability that a visible keypoint is not reported.
        confidence_range: (low, high) range of the reported confidence, drawn uniformly
            for every reported detection (correct or outlier alike).
    """

    noise_px: float = 1.0
    outlier_rate: float = 0.15
    outlier_shift_px: tuple[float, float] = (40.0, 120.0)
    dropout_rate: float = 0.10
    confidence_range: tuple[float, float] = (0.5, 1.0)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.noise_px) and self.noise_px >= 0):
            raise ValidationError(f"noise_px: {self.noise_px!r}, expected pixels >= 0")
        for name in ("outlier_rate", "dropout_rate"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValidationError(f"{name}: {v!r}, expected a probability in [0, 1]")
        if self.outlier_rate + self.dropout_rate > 1:
            raise ValidationError(f"outlier_rate + dropout_rate = {self.outlier_rate + self.dropout_rate}, expected <= 1")
        lo, hi = self.outlier_shift_px
        if not 0 <= lo <= hi:
            raise ValidationError(f"outlier_shift_px: {self.outlier_shift_px!r}, expected 0 <= min <= max pixels")
        clo, chi = self.confidence_range
        if not 0 < clo <= chi <= 1:
            raise ValidationError(f"confidence_range: {self.confidence_range!r}, expected 0 < low <= high <= 1")


@dataclass(frozen=True, eq=False)
class GroundTruthMask:
    """What the synthetic estimator did to every detection, all (C, T, 21) bool.

    Attributes:
        visible: the true keypoint projects in front of the camera and inside its image.
        correct: reported with noise only.
        outlier: reported, but shifted.
        dropped: visible but not reported.
    """

    visible: np.ndarray
    correct: np.ndarray
    outlier: np.ndarray
    dropped: np.ndarray

    @property
    def correct_views(self) -> np.ndarray:
        """(T, 21) int: how many cameras reported each keypoint correctly."""
        return self.correct.sum(axis=0)


def synthetic_views(
    rig: CameraRig,
    keypoints: np.ndarray,
    corruption: ViewCorruption,
    rng: np.random.Generator,
    timestamps: np.ndarray | None = None,
) -> tuple[Keypoints2D, GroundTruthMask]:
    """Project true keypoints into every camera of `rig` and corrupt them.

    Args:
        rig: the cameras (their distortion is applied).
        keypoints: (T, 21, 3) true keypoints in the world frame, metres; NaN entries
            (not known) are not seen by any camera.
        corruption: noise, outliers, dropouts.
        rng: the source of randomness.
        timestamps: (T,) seconds to attach, optional.

    Returns:
        The detections (camera order of the rig) and the ground truth of what each is.
    """
    kp = np.asarray(keypoints, float)
    if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3):
        raise ValidationError(f"keypoints: shape {kp.shape}, expected (T, {NUM_KEYPOINTS}, 3)")
    clean = rig.project(kp)  # (C, T, 21, 2), NaN behind a camera
    inside = np.stack([cam.in_image(uv) for cam, uv in zip(rig.cameras, clean)])
    visible = inside & np.isfinite(clean).all(axis=-1)
    shape = visible.shape
    u = rng.random(shape)
    dropped = visible & (u < corruption.dropout_rate)
    outlier = visible & ~dropped & (u < corruption.dropout_rate + corruption.outlier_rate)
    correct = visible & ~dropped & ~outlier
    points = clean + rng.normal(0.0, corruption.noise_px, clean.shape) if corruption.noise_px > 0 else clean.copy()
    lo, hi = corruption.outlier_shift_px
    length = rng.uniform(lo, hi, shape)
    angle = rng.uniform(0.0, 2 * np.pi, shape)
    shift = np.stack([np.cos(angle), np.sin(angle)], axis=-1) * length[..., None]
    points = np.where(outlier[..., None], clean + shift, points)
    reported = correct | outlier
    points[~reported] = np.nan
    confidence = np.where(reported, rng.uniform(*corruption.confidence_range, shape), 0.0)
    detections = Keypoints2D(rig.names, points, confidence, timestamps)
    return detections, GroundTruthMask(visible, correct, outlier, dropped)
