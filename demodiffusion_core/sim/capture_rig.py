"""The simulation's capture cameras as a calibrated `CameraRig` (exact ground truth).

MuJoCo cameras look along their -z axis with +y up; OpenCV cameras look along +z with
+y down, so the rig's rotation is MuJoCo's times diag(1, -1, -1). The intrinsics follow
from the vertical field of view; square pixels, no distortion. The principal point is
at the image centre in OpenCV's pixel-centre convention, ((W - 1) / 2, (H - 1) / 2).
"""
from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np

from demodiffusion_core.capture.rig import Camera, CameraRig
from demodiffusion_core.sim.scene import CAPTURE_CAMERAS

_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """(3, 3) K of a MuJoCo camera with vertical field of view `fovy_deg` rendered at width x height."""
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def rig_from_model(
    model: mujoco.MjModel,
    data: mujoco.MjData | None = None,
    names: Sequence[str] = CAPTURE_CAMERAS,
    width: int = 640,
    height: int = 480,
) -> CameraRig:
    """The named MuJoCo cameras as a rig in the world (robot base) frame.

    Args:
        model: the compiled scene.
        data: its state (camera poses after `mj_forward`); a fresh forward pass if None.
        names: camera names (default: the four capture cameras).
        width, height: the image size they are rendered at, pixels.
    """
    if data is None:
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
    cams = []
    for name in names:
        cam = model.camera(name)
        T = np.eye(4)
        T[:3, :3] = data.cam_xmat[cam.id].reshape(3, 3) @ _MJ_TO_CV
        T[:3, 3] = data.cam_xpos[cam.id]
        K = intrinsics_from_fovy(float(model.cam_fovy[cam.id]), width, height)
        cams.append(Camera(name, width, height, K, np.zeros(5), T))
    return CameraRig(tuple(cams), "robot_base")
