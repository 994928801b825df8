"""A parallel stereo pair that films a drawn hand: the depth is known in closed form.

Two cameras 0.16 m apart along x (f = 600 px, 640x480) see the hand 160 px apart, so
MediaPipe + triangulation must put it at Z = f B / d = 0.6 m (where the drawn hand is
about 9 cm across: a human hand's size, which the studio's plausibility check expects).
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.capture.rig import Camera, CameraRig

F_PX, BASELINE_M, DISPARITY_PX = 600.0, 0.16, 160.0
DEPTH_M = F_PX * BASELINE_M / DISPARITY_PX


def stereo_rig() -> CameraRig:
    cams = []
    for name, x in (("c0", -BASELINE_M / 2), ("c1", BASELINE_M / 2)):
        T = np.eye(4)
        T[0, 3] = x
        cams.append(Camera(name, 640, 480, [[F_PX, 0, 319.5], [0, F_PX, 239.5], [0, 0, 1]], np.zeros(5), T))
    return CameraRig(tuple(cams))


def stereo_hand_frames(frames: int, drift_px: float = 2.0) -> dict[str, list[np.ndarray]]:
    """Per camera, `frames` RGB images of the drawn hand moving right by `drift_px` a frame."""
    from bench.mediapipe import drawn_hand

    return {name: [drawn_hand(scale=0.7, center=(320 + shift + drift_px * i, 300))[0] for i in range(frames)]
            for name, shift in (("c0", DISPARITY_PX / 2), ("c1", -DISPARITY_PX / 2))}
