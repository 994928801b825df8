"""A synthetic human demonstration as the simulated capture rig records it.

The true keypoints of a `HumanDemo` are seen by the scene's four capture cameras through
the synthetic estimator (pixel noise, outliers, dropouts) and triangulated back: the same
path a real demonstration takes through `process-demo`, with ground truth beside it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.capture.synthetic_views import ViewCorruption, synthetic_views
from demodiffusion_core.capture.triangulation import (
    Triangulation,
    TriangulationConfig,
    to_hand_trajectory,
    triangulate,
)
from demodiffusion_core.sim.capture_rig import rig_from_model
from demodiffusion_core.sim.human import HumanDemo
from demodiffusion_core.sim.scene import SceneConfig, build_scene
from demodiffusion_core.types import HandTrajectory


@dataclass(frozen=True, eq=False)
class RigCapture:
    """What the simulated rig recorded.

    Attributes:
        hand: the raw triangulated hand (T frames, NaN / invalid where the views could
            not agree), at the demo's rate and timestamps; filter it as a real capture.
        rig: the capture cameras (exact calibration).
        triangulation: per-keypoint reprojection errors and inlier views.
    """

    hand: HandTrajectory
    rig: CameraRig
    triangulation: Triangulation


def simulated_capture_rig(scene_config: SceneConfig | None = None) -> CameraRig:
    """The four capture cameras of the simulated scene, 640x480."""
    return rig_from_model(build_scene(scene_config))


def capture_with_rig(
    human: HumanDemo,
    rng: np.random.Generator,
    corruption: ViewCorruption = ViewCorruption(),
    rig: CameraRig | None = None,
    config: TriangulationConfig = TriangulationConfig(),
) -> RigCapture:
    """Record `human`'s true keypoints with the capture rig and triangulate them.

    Args:
        human: a synthetic demo; its `clean_keypoints` (T, 21, 3) are what the cameras see.
        rng: the only source of randomness (the estimator's noise).
        corruption: how the per-view estimator errs (default: 1 px noise, 15 % outliers
            of 40-120 px, 10 % dropouts).
        rig: the cameras; default the simulated scene's capture rig.
        config: the triangulation settings.
    """
    rig = rig or simulated_capture_rig()
    timestamps = np.asarray(human.hand.timestamps)
    kp2d, _ = synthetic_views(rig, np.asarray(human.clean_keypoints), corruption, rng, timestamps=timestamps)
    tri = triangulate(rig, kp2d, config)
    hand = to_hand_trajectory(tri, rate_hz=human.hand.rate_hz, timestamps=timestamps,
                              handedness=human.hand.handedness)
    return RigCapture(hand=hand, rig=rig, triangulation=tri)
