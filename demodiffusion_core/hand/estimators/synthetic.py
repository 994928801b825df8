"""A synthetic per-view estimator: the true keypoints projected through the rig's cameras.

For simulation and tests: the true 3D keypoints of a demo (T, 21, 3) are projected into
every camera of a rig and corrupted by `synthetic_views` (pixel noise, outliers
shifted 40-120 px, dropouts; its module docstring has the model). The detections are
drawn once, at construction, for all views, so one seed gives one set of views;
`estimate_video(frames, view=NAME)` then returns NAME's detections for its T frames.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.capture.synthetic_views import GroundTruthMask, ViewCorruption, synthetic_views
from demodiffusion_core.hand.estimators.base import PerViewKeypointsEstimator, check_handedness
from demodiffusion_core.hand.estimators.imported import views_from_keypoints2d


class SyntheticEstimator(PerViewKeypointsEstimator):
    """True keypoints seen through a rig, with noise, outliers and dropouts.

    Args:
        rig: the cameras (names are the views).
        keypoints: (T, 21, 3) true keypoints in the world frame, metres (NaN: unknown).
        corruption: the detector's error model (default: 1 px noise, 15% outliers,
            10% dropouts).
        rng: randomness (default seed 0).
        handedness: the hand reported.

    Attributes:
        keypoints2d: the detections of every view (a `Keypoints2D`).
        truth: what was done to each detection (`GroundTruthMask`).
    """

    name = "synthetic"

    def __init__(
        self,
        rig: CameraRig,
        keypoints: np.ndarray,
        corruption: ViewCorruption | None = None,
        rng: np.random.Generator | None = None,
        *,
        handedness: str = "right",
    ) -> None:
        check_handedness("handedness", handedness)
        kp2d, truth = synthetic_views(
            rig, keypoints, corruption or ViewCorruption(), rng if rng is not None else np.random.default_rng(0)
        )
        self.keypoints2d = kp2d
        self.truth: GroundTruthMask = truth
        super().__init__(views_from_keypoints2d(kp2d, handedness), "synthetic estimator")
