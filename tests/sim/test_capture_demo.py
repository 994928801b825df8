"""A synthetic human recorded by the simulated capture rig: triangulated back near the truth."""
from __future__ import annotations

import numpy as np

from demodiffusion_core.capture.synthetic_views import ViewCorruption
from demodiffusion_core.sim.capture_demo import capture_with_rig, simulated_capture_rig
from demodiffusion_core.sim.human import synthesize_demo
from demodiffusion_core.sim.scene import CAPTURE_CAMERAS
from demodiffusion_core.sim.tasks import make_task


def test_the_rig_records_the_human_within_millimetres() -> None:
    human = synthesize_demo(make_task("close_laptop"), rng=np.random.default_rng(1))
    rig = simulated_capture_rig()
    assert rig.names == CAPTURE_CAMERAS
    cap = capture_with_rig(human, np.random.default_rng(2), rig=rig)
    truth = np.asarray(human.clean_keypoints)
    assert cap.hand.num_frames == len(truth)
    np.testing.assert_array_equal(cap.hand.timestamps, human.hand.timestamps)
    valid = np.asarray(cap.hand.valid)
    err = np.linalg.norm(np.asarray(cap.hand.keypoints)[valid] - truth[valid], axis=-1)
    assert valid.mean() > 0.8
    assert np.median(err) < 0.005
    assert np.isnan(np.asarray(cap.hand.keypoints)[~valid]).all()  # invalid is NaN, never zero


def test_a_perfect_estimator_gives_the_truth() -> None:
    human = synthesize_demo(make_task("close_laptop"), rng=np.random.default_rng(1))
    perfect = ViewCorruption(noise_px=0.0, outlier_rate=0.0, dropout_rate=0.0)
    cap = capture_with_rig(human, np.random.default_rng(0), perfect)
    valid = np.asarray(cap.hand.valid)
    assert valid.mean() > 0.95  # only keypoints fewer than two cameras see are lost
    np.testing.assert_allclose(np.asarray(cap.hand.keypoints)[valid], np.asarray(human.clean_keypoints)[valid], atol=1e-6)
