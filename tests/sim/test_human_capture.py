"""The optional per-camera calibration error of the simulated capture rig
(`sim.capture_demo.perturb_rig`): off by default, each camera moved by its own rigid
error when asked, and the triangulated hand is off accordingly (checked against the
true keypoints)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from demodiffusion_core.capture.synthetic_views import ViewCorruption
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.capture_demo import capture_with_rig, perturb_rig, simulated_capture_rig
from demodiffusion_core.sim.human import HumanDemoParams, synthesize_demo
from demodiffusion_core.sim.tasks import make_task

PERFECT = ViewCorruption(noise_px=0.0, outlier_rate=0.0, dropout_rate=0.0)


def test_perturb_rig_moves_each_camera_by_its_own_rigid_error():
    rig = simulated_capture_rig()
    moved = perturb_rig(rig, 0.01, 0.02, np.random.default_rng(0))
    shifts, angles = [], []
    for a, b in zip(rig.cameras, moved.cameras):
        np.testing.assert_array_equal(a.K, b.K)
        R = a.T_world_cam[:3, :3].T @ b.T_world_cam[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        angles.append(np.linalg.norm(Rotation.from_matrix(R).as_rotvec()))
        shifts.append(np.linalg.norm(b.T_world_cam[:3, 3] - a.T_world_cam[:3, 3]))
    assert len(set(np.round(shifts, 9))) == len(shifts)  # independent per camera
    assert 0.0 < np.mean(shifts) < 0.05 and 0.0 < np.mean(angles) < 0.1
    same = perturb_rig(rig, 0.0, 0.0, np.random.default_rng(0))
    for a, b in zip(rig.cameras, same.cameras):
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
    with pytest.raises(ValidationError, match="extrinsic"):
        perturb_rig(rig, -0.01, 0.0, np.random.default_rng(0))


def test_a_miscalibrated_rig_triangulates_the_hand_off_the_truth():
    human = synthesize_demo(make_task("wipe_table"), HumanDemoParams().clean(), np.random.default_rng(1))
    truth = np.asarray(human.clean_keypoints)

    def error(**kw) -> tuple[float, float]:
        cap = capture_with_rig(human, np.random.default_rng(3), PERFECT, **kw)
        valid = np.asarray(cap.hand.valid)
        return float(valid.mean()), float(np.median(np.linalg.norm(np.asarray(cap.hand.keypoints)[valid] - truth[valid],
                                                                   axis=-1)))

    exact_valid, exact = error()
    off_valid, off = error(extrinsic_error_m=0.005)
    assert exact < 1e-5 and exact_valid > 0.95
    assert 5e-4 < off < 0.03 and off > 100 * exact and off_valid > 0.5
