"""Per-view hand estimators: frames of one camera in, 21 keypoints in pixels out.

- `base`: the interface (`HandEstimator`, `FrameHandEstimator`), `HandDetection`,
  `ViewKeypoints`.
- `mediapipe`: MediaPipe Hands, the CPU default (runs offline).
- `synthetic`: true keypoints projected through a rig with noise, outliers, dropouts.
- `imported`: keypoints computed elsewhere (HaMeR, WiLoR, ...), read from a file.

Import the submodules directly; `mediapipe` loads the MediaPipe graph only when used.
"""
from demodiffusion_core.hand.estimators.base import (
    FrameHandEstimator,
    HandDetection,
    HandEstimator,
    PerViewKeypointsEstimator,
    ViewKeypoints,
)

__all__ = ["FrameHandEstimator", "HandDetection", "HandEstimator", "PerViewKeypointsEstimator", "ViewKeypoints"]
