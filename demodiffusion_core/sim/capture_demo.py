"""A synthetic human demonstration as the simulated capture rig records it.

The true keypoints of a `HumanDemo` are seen by the scene's four capture cameras through
the synthetic estimator (pixel noise, outliers, dropouts) and triangulated back: the same
path a real demonstration takes through `process-demo`, with ground truth beside it.

Optionally the rig is mis-calibrated (`extrinsic_error_m`, `extrinsic_error_rad`, off by
default): the views are made with the true cameras, but triangulated with camera poses
each off by its own random rigid error (`perturb_rig`), as a real rig whose extrinsics
were estimated with an error. Size: the authors' release rig carries hand-made
corrections (`mv_shift` in camera.yaml) of the four camera positions of 0.3, 3.7, 5.0 and
5.2 cm, 2.3 cm RMS per axis and camera (`RELEASE_EXTRINSIC_ERROR_M`); they publish no
rotation correction, so no rotation size is measured here (`extrinsic_error_rad` is
there for a user's own figure).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.capture.synthetic_views import ViewCorruption, synthetic_views
from demodiffusion_core.capture.triangulation import (
    Triangulation,
    TriangulationConfig,
    to_hand_trajectory,
    triangulate,
)
from demodiffusion_core.errors import ValidationError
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
        rig: the capture cameras the hand was triangulated with (exact calibration
            unless an extrinsic error was asked for).
        triangulation: per-keypoint reprojection errors and inlier views.
    """

    hand: HandTrajectory
    rig: CameraRig
    triangulation: Triangulation


def simulated_capture_rig(scene_config: SceneConfig | None = None) -> CameraRig:
    """The four capture cameras of the simulated scene, 640x480."""
    return rig_from_model(build_scene(scene_config))


#: RMS per axis of the authors' own per-camera position corrections (release
#: camera.yaml `mv_shift`: (-1.3, 4.0, 3.0), (-0.3, 0, 0), (-3.8, -2.5, -2.0),
#: (-1.3, -3.5, 0) cm), metres.
RELEASE_EXTRINSIC_ERROR_M = 0.023


def perturb_rig(rig: CameraRig, sigma_m: float, sigma_rad: float, rng: np.random.Generator) -> CameraRig:
    """The rig with each camera's pose off by its own rigid error: its centre moved by
    ~N(0, sigma_m) per axis, its orientation turned by ~N(0, sigma_rad) per axis (a
    rotation vector in the camera frame). Intrinsics are kept."""
    if not (np.isfinite(sigma_m) and sigma_m >= 0 and np.isfinite(sigma_rad) and sigma_rad >= 0):
        raise ValidationError(f"extrinsic error: {sigma_m!r} m, {sigma_rad!r} rad, expected both >= 0")
    cams = []
    for cam in rig.cameras:
        T = np.array(cam.T_world_cam, dtype=np.float64)
        T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(rng.normal(0.0, 1.0, 3) * sigma_rad).as_matrix()
        T[:3, 3] = T[:3, 3] + rng.normal(0.0, 1.0, 3) * sigma_m
        cams.append(replace(cam, T_world_cam=T))
    return replace(rig, cameras=tuple(cams))


def capture_with_rig(
    human: HumanDemo,
    rng: np.random.Generator,
    corruption: ViewCorruption = ViewCorruption(),
    rig: CameraRig | None = None,
    config: TriangulationConfig = TriangulationConfig(),
    extrinsic_error_m: float = 0.0,
    extrinsic_error_rad: float = 0.0,
) -> RigCapture:
    """Record `human`'s true keypoints with the capture rig and triangulate them.

    Args:
        human: a synthetic demo; its `clean_keypoints` (T, 21, 3) are what the cameras see.
        rng: the only source of randomness (the estimator's noise).
        corruption: how the per-view estimator errs (default: 1 px noise, 15 % outliers
            of 40-120 px, 10 % dropouts).
        rig: the cameras; default the simulated scene's capture rig.
        config: the triangulation settings.
        extrinsic_error_m, extrinsic_error_rad: per-camera calibration error the
            triangulation is done with (`perturb_rig`; drawn after the views from
            `rng`); default 0: the exact rig. `RigCapture.rig` is the rig used to
            triangulate.
    """
    rig = rig or simulated_capture_rig()
    timestamps = np.asarray(human.hand.timestamps)
    kp2d, _ = synthetic_views(rig, np.asarray(human.clean_keypoints), corruption, rng, timestamps=timestamps)
    if extrinsic_error_m > 0 or extrinsic_error_rad > 0:
        rig = perturb_rig(rig, extrinsic_error_m, extrinsic_error_rad, rng)
    tri = triangulate(rig, kp2d, config)
    hand = to_hand_trajectory(tri, rate_hz=human.hand.rate_hz, timestamps=timestamps,
                              handedness=human.hand.handedness)
    return RigCapture(hand=hand, rig=rig, triangulation=tri)
