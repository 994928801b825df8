"""Triangulation against synthetic ground truth: the real release demo projected into the
simulation's four capture cameras and into the imported release rig, with noise,
outliers and dropouts; plus the 2D keypoint format and the synthetic estimator."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from demodiffusion_core.capture.keypoints2d import Keypoints2D, load_keypoints2d, save_keypoints2d
from demodiffusion_core.capture.rig import Camera, CameraRig, import_release_calibration
from demodiffusion_core.capture.synthetic_views import ViewCorruption, synthetic_views
from demodiffusion_core.capture.triangulation import (
    TriangulationConfig,
    to_hand_trajectory,
    triangulate,
    undistort_pixels,
)
from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.sim.capture_rig import rig_from_model
from demodiffusion_core.sim.scene import build_scene

RELEASE_CALIBRATION = (
    Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "demodiffusion_release" / "camera_calibration"
).resolve()
CLEAN = ViewCorruption(noise_px=0.0, outlier_rate=0.0, dropout_rate=0.0, confidence_range=(1.0, 1.0))


@pytest.fixture(scope="module")
def hand(real_demo_path) -> np.ndarray:
    return np.load(real_demo_path)


@pytest.fixture(scope="module")
def sim_rig() -> CameraRig:
    return rig_from_model(build_scene())


@pytest.fixture(scope="module")
def release_rig() -> CameraRig:
    if not RELEASE_CALIBRATION.is_dir():
        pytest.skip(f"release calibration not present at {RELEASE_CALIBRATION}")
    return import_release_calibration(RELEASE_CALIBRATION)[0]


def errors_mm(tri, truth) -> np.ndarray:
    return 1e3 * np.linalg.norm(tri.points - truth, axis=-1)


# --------------------------------------------------------------------------- done-when figures


@pytest.mark.parametrize("seed", [0, 1])
def test_corrupted_views_meet_the_issue_figures(hand, sim_rig, seed) -> None:
    """1 px noise, 15% outliers shifted 40-120 px, 10% dropouts, 4 views, no filtering."""
    det, gt = synthetic_views(sim_rig, hand, ViewCorruption(), np.random.default_rng(seed))
    assert 0.13 < gt.outlier.sum() / gt.visible.sum() < 0.17
    assert 0.08 < gt.dropped.sum() / gt.visible.sum() < 0.12
    tri = triangulate(sim_rig, det)
    err = errors_mm(tri, hand)
    valid = tri.valid
    assert np.median(err[valid]) < 5.0
    assert np.mean(err[valid] > 30.0) < 0.02
    unsupported = gt.correct_views < 2  # no two correct views: cannot be triangulated right
    assert unsupported.sum() > 100
    assert np.mean(~valid[unsupported]) >= 0.80
    assert np.mean(~valid[gt.correct_views == 0]) >= 0.80
    # and it does not throw the good ones away
    assert np.mean(valid[gt.correct_views >= 3]) > 0.99
    assert np.mean(valid[gt.correct_views >= 2]) > 0.9
    # invalid means NaN, never zero
    assert np.isnan(tri.points[~valid]).all() and np.isnan(tri.reprojection_error_px[~valid]).all()
    assert not tri.inlier_views[~valid].any()
    # the reported inliers are the correct detections, nearly always
    correct = np.moveaxis(gt.correct, 0, -1)
    assert np.mean(correct[tri.inlier_views]) > 0.99
    assert np.nanmedian(tri.reprojection_error_px) < 1.5


def test_robust_beats_plain_dlt_over_all_views(hand, sim_rig) -> None:
    """Without RANSAC (every seen view in one DLT) the outliers drag the points off."""
    det, _ = synthetic_views(sim_rig, hand, ViewCorruption(), np.random.default_rng(3))
    tri = triangulate(sim_rig, det)
    pts = []
    P = sim_rig.projection_matrices
    for c in range(len(sim_rig)):
        pts.append(det.points[c].reshape(-1, 2))
    obs = np.stack(pts, axis=1)  # (N, C, 2), no distortion in the sim rig
    A = []
    for c in range(len(sim_rig)):
        rows = np.stack([obs[:, c, :1] * P[c, 2] - P[c, 0], obs[:, c, 1:] * P[c, 2] - P[c, 1]], axis=1)
        A.append(np.nan_to_num(rows))
    A = np.concatenate(A, axis=1)
    enough = np.isfinite(obs).all(-1).sum(-1) >= 2
    X = np.full((len(obs), 3), np.nan)
    h = np.linalg.svd(A[enough])[2][:, -1]
    X[enough] = h[:, :3] / h[:, 3:]
    plain = 1e3 * np.linalg.norm(X.reshape(hand.shape) - hand, axis=-1)
    ours = errors_mm(tri, hand)
    assert np.nanmean(plain > 30) > 5 * np.mean(ours[tri.valid] > 30)


def test_noise_free_release_rig_round_trip_within_1mm(hand, release_rig) -> None:
    det, gt = synthetic_views(release_rig, hand, CLEAN, np.random.default_rng(0))
    assert gt.visible.all(axis=(1, 2)).sum() == 3  # cam3 sees part of the demo outside its image
    tri = triangulate(release_rig, det)
    assert tri.valid.all()
    assert errors_mm(tri, hand).max() < 1.0
    assert np.nanmax(tri.reprojection_error_px) < 1e-6


def test_release_rig_with_corruption(hand, release_rig) -> None:
    det, gt = synthetic_views(release_rig, hand, ViewCorruption(), np.random.default_rng(5))
    tri = triangulate(release_rig, det)
    err = errors_mm(tri, hand)
    assert np.median(err[tri.valid]) < 5.0 and np.mean(err[tri.valid] > 30) < 0.02
    assert np.mean(~tri.valid[gt.correct_views < 2]) >= 0.8


def test_refinement_lowers_the_error(hand, sim_rig) -> None:
    det, _ = synthetic_views(sim_rig, hand[:60], ViewCorruption(noise_px=2.0, outlier_rate=0, dropout_rate=0),
                             np.random.default_rng(2))
    config = TriangulationConfig(ransac_threshold_px=8.0)
    refined = errors_mm(triangulate(sim_rig, det, config), hand[:60])
    dlt = errors_mm(triangulate(sim_rig, det, TriangulationConfig(ransac_threshold_px=8.0, refine=False)), hand[:60])
    assert np.nanmean(refined) < np.nanmean(dlt)


def test_confidence_weights_the_views(hand, sim_rig) -> None:
    """A view 2 px off pulls the point less when its confidence is low."""
    det, _ = synthetic_views(sim_rig, hand[:20], CLEAN, np.random.default_rng(0))
    pts = det.points.copy()
    pts[0] += 2.0
    conf = np.ones_like(det.confidence)
    high = triangulate(sim_rig, Keypoints2D(det.cameras, pts, conf))
    conf[0] = 0.05
    low = triangulate(sim_rig, Keypoints2D(det.cameras, pts, conf))
    assert high.inlier_views[..., 0].all() and low.inlier_views[..., 0].all()
    assert errors_mm(low, hand[:20]).mean() < 0.5 * errors_mm(high, hand[:20]).mean()


# --------------------------------------------------------------------------- invalid cases


def test_what_cannot_be_triangulated_is_invalid_not_zero(hand, sim_rig) -> None:
    det, _ = synthetic_views(sim_rig, hand[:10], CLEAN, np.random.default_rng(0))
    pts, conf = det.points.copy(), det.confidence.copy()
    conf[:, 0] = 0.0             # frame 0: nobody saw anything
    conf[1:, 1, :5] = 0.0        # frame 1, keypoints 0-4: one view only
    pts[1, 2, 7] += (60.0, 0.0)  # frame 2, keypoint 7: two views left, one of them off by 60 px ...
    conf[2:, 2, 7] = 0.0         # ... so the two disagree
    tri = triangulate(sim_rig, Keypoints2D(det.cameras, pts, conf))
    assert not tri.valid[0].any() and not tri.valid[1, :5].any() and not tri.valid[2, 7]
    assert np.isnan(tri.points[0]).all() and np.isnan(tri.points[1, :5]).all() and np.isnan(tri.points[2, 7]).all()
    assert tri.valid.sum() == 10 * 21 - 21 - 5 - 1
    assert errors_mm(tri, hand[:10])[tri.valid].max() < 1e-3
    traj = to_hand_trajectory(tri, rate_hz=15.0)
    assert np.isnan(traj.keypoints[0]).all() and not traj.valid[0].any()
    assert (traj.confidence[~traj.valid] == 0).all() and (traj.confidence[traj.valid] == 1).all()
    np.testing.assert_allclose(traj.timestamps, np.arange(10) / 15.0)


def test_two_views_agreeing_by_chance_make_a_keypoint_ambiguous(hand, sim_rig) -> None:
    """View 2 reports a point on view 0's ray 15 cm deeper: pairs (0, 1) and (0, 2) both
    explain two views exactly. With view 3 silent, nothing says which is right."""
    det, _ = synthetic_views(sim_rig, hand[:1], CLEAN, np.random.default_rng(0))
    cam0 = sim_rig.cameras[0]
    X = hand[0, 8]
    ray = (X - cam0.center) / np.linalg.norm(X - cam0.center)
    pts, conf = det.points.copy(), det.confidence.copy()
    pts[2, 0, 8] = sim_rig.cameras[2].project(X + 0.15 * ray)
    conf[3, 0, 8] = 0.0
    tri = triangulate(sim_rig, Keypoints2D(det.cameras, pts, conf))
    assert not tri.valid[0, 8] and tri.valid[0, np.arange(21) != 8].all()
    conf[3, 0, 8] = 1.0  # view 3 confirms the true point: 3 inliers beat 2
    tri = triangulate(sim_rig, Keypoints2D(det.cameras, pts, conf))
    assert tri.valid[0, 8] and list(tri.inlier_views[0, 8]) == [True, True, False, True]
    assert np.linalg.norm(tri.points[0, 8] - X) < 1e-6


def test_min_views_three_rejects_two_view_points(hand, sim_rig) -> None:
    det, _ = synthetic_views(sim_rig, hand[:5], CLEAN, np.random.default_rng(0))
    conf = det.confidence.copy()
    conf[2:, :, :3] = 0.0  # keypoints 0-2 seen by two cameras only
    kp = Keypoints2D(det.cameras, det.points, conf)
    assert triangulate(sim_rig, kp).valid.all()
    tri3 = triangulate(sim_rig, kp, TriangulationConfig(min_views=3))
    assert not tri3.valid[:, :3].any() and tri3.valid[:, 3:].all()


def test_camera_subsets_order_and_missing_cameras(hand, sim_rig) -> None:
    det, _ = synthetic_views(sim_rig, hand[:5], CLEAN, np.random.default_rng(0))
    # detections for 3 of the 4 rig cameras, in another order: fine
    sub = det.select([det.cameras[2], det.cameras[0], det.cameras[3]])
    tri = triangulate(sim_rig, sub)
    assert tri.cameras == sub.cameras and tri.inlier_views.shape == (5, 21, 3)
    assert errors_mm(tri, hand[:5]).max() < 1e-3
    with pytest.raises(ValidationError, match="1 camera"):
        triangulate(sim_rig, det.select(det.cameras[:1]))
    renamed = Keypoints2D(("cam_x",) + det.cameras[1:], det.points, det.confidence)
    with pytest.raises(ValidationError, match=r"cameras \['cam_x'\] are not in the rig"):
        triangulate(sim_rig, renamed)


def test_distortion_is_removed_before_triangulating(hand, sim_rig) -> None:
    dists = [[-0.35, 0.15, 0.002, -0.002, -0.03], [0.3, -0.2, -0.002, 0.003, 0.05],
             [-0.3, 0.1, 0.0, 0.0, 0.0], [0.25, 0.0, 0.001, 0.001, 0.0]]
    rig = CameraRig(tuple(Camera(c.name, c.width, c.height, c.K, d, c.T_world_cam) for c, d in zip(sim_rig.cameras, dists)))
    det, _ = synthetic_views(rig, hand, CLEAN, np.random.default_rng(0))
    tri = triangulate(rig, det)
    assert tri.valid.all() and errors_mm(tri, hand).max() < 1e-3
    # ignoring the distortion would be wrong by far more
    naive = triangulate(sim_rig, det, TriangulationConfig(ransac_threshold_px=50.0))
    assert np.nanmax(errors_mm(naive, hand)) > 1.0 and np.nanmax(naive.reprojection_error_px) > 2.0


def test_undistort_pixels_matches_opencv_and_the_truth(hand, sim_rig) -> None:
    c = sim_rig.cameras[0]
    cam = Camera("d", c.width, c.height, c.K, [0.12, -0.25, 0.001, -0.0015, 0.08], c.T_world_cam)
    uv = cam.project(hand).reshape(-1, 2)
    mine = undistort_pixels(cam, uv)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-14)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist, criteria=criteria).reshape(-1, 2)
    np.testing.assert_allclose(mine, ref, atol=1e-12)
    pc = cam.to_camera(hand).reshape(-1, 3)
    np.testing.assert_allclose(mine, pc[:, :2] / pc[:, 2:], atol=1e-12)
    assert np.isnan(undistort_pixels(cam, np.full((3, 2), np.nan))).all()


def test_summary_figures(hand, sim_rig) -> None:
    det, gt = synthetic_views(sim_rig, hand[:50], ViewCorruption(), np.random.default_rng(0))
    tri = triangulate(sim_rig, det)
    s = tri.summary()
    assert s["frames"] == 50 and s["keypoints"] == 50 * 21
    assert s["valid_fraction"] == pytest.approx(tri.valid.mean())
    assert 0 < s["reprojection_error_px"]["median"] <= s["reprojection_error_px"]["p95"] <= s["reprojection_error_px"]["max"]
    assert set(s["per_camera"]) == set(det.cameras)
    for c, name in enumerate(det.cameras):
        per = s["per_camera"][name]
        assert per["seen_fraction"] == pytest.approx(det.seen[c].mean())
        assert 0.7 < per["inlier_fraction"] <= 0.9  # about 85% of the reported detections are correct
    assert 2 < s["inlier_views_mean"] <= 4


def test_progress_reports_every_chunk(hand, sim_rig) -> None:
    det, _ = synthetic_views(sim_rig, hand[:10], ViewCorruption(), np.random.default_rng(0))
    calls = []
    chunked = triangulate(sim_rig, det, TriangulationConfig(chunk_points=64), progress=lambda d, n: calls.append((d, n)))
    assert calls[-1] == (210, 210) and len(calls) == 4
    whole = triangulate(sim_rig, det)
    np.testing.assert_array_equal(chunked.valid, whole.valid)
    np.testing.assert_allclose(chunked.points[chunked.valid], whole.points[whole.valid])


@pytest.mark.parametrize(
    "kwargs, match",
    [({"min_views": 1}, "min_views"), ({"ransac_threshold_px": 0}, "ransac_threshold_px"),
     ({"min_ray_angle_deg": 95}, "min_ray_angle_deg"), ({"chunk_points": 0}, "chunk_points"),
     ({"min_confidence": 1.0}, "min_confidence")],
)
def test_config_validation(kwargs, match) -> None:
    with pytest.raises(ValidationError, match=match):
        TriangulationConfig(**kwargs)


# --------------------------------------------------------------------------- synthetic views


def test_synthetic_views_ground_truth(hand, sim_rig) -> None:
    det, gt = synthetic_views(sim_rig, hand, ViewCorruption(), np.random.default_rng(0))
    clean = sim_rig.project(hand)
    d = np.linalg.norm(det.points - clean, axis=-1)
    assert np.all(det.seen == (gt.correct | gt.outlier))
    assert 0.9 < np.std((det.points - clean)[gt.correct]) < 1.1
    assert d[gt.outlier].min() > 40 - 5 and d[gt.outlier].max() < 120 + 5
    assert np.isnan(det.points[~det.seen]).all() and (det.confidence[~det.seen] == 0).all()
    assert det.confidence[det.seen].min() >= 0.5
    # confidence carries no hint of which detections are outliers
    assert abs(det.confidence[gt.outlier].mean() - det.confidence[gt.correct].mean()) < 0.02


def test_points_behind_or_outside_a_camera_are_not_seen(sim_rig) -> None:
    cam = sim_rig.cameras[0]
    pts = np.tile(np.array([0.5, 0.0, 0.15]), (1, 21, 1))
    pts[0, 1] = cam.center - 0.2 * cam.T_world_cam[:3, 2]     # behind camera 0
    pts[0, 2] = cam.center + 0.5 * cam.T_world_cam[:3, 2] + 2.0 * cam.T_world_cam[:3, 0]  # far off to its side
    pts[0, 3] = np.nan
    det, gt = synthetic_views(sim_rig, pts, CLEAN, np.random.default_rng(0))
    assert gt.visible[0, 0, 0] and not gt.visible[0, 0, 1] and not gt.visible[0, 0, 2] and not gt.visible[:, 0, 3].any()
    assert not det.seen[0, 0, 1] and not det.seen[0, 0, 2] and np.isnan(det.points[0, 0, 1:4]).all()


def test_corruption_validation() -> None:
    with pytest.raises(ValidationError, match="outlier_rate"):
        ViewCorruption(outlier_rate=1.5)
    with pytest.raises(ValidationError, match="expected <= 1"):
        ViewCorruption(outlier_rate=0.6, dropout_rate=0.6)
    with pytest.raises(ValidationError, match="outlier_shift_px"):
        ViewCorruption(outlier_shift_px=(50.0, 10.0))


# --------------------------------------------------------------------------- kp2d format


def test_kp2d_round_trip_and_normalization(tmp_path) -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 640, (2, 4, 21, 2))
    conf = rng.uniform(0.2, 1.0, (2, 4, 21))
    pts[0, 1, 3] = np.nan      # not seen but with a confidence: confidence becomes 0
    conf[1, 2, 5] = 0.0        # confidence 0 but with pixels: pixels become NaN
    kp = Keypoints2D(("a", "b"), pts, conf, timestamps=np.arange(4) / 30.0)
    assert kp.confidence[0, 1, 3] == 0 and np.isnan(kp.points[1, 2, 5]).all()
    assert kp.seen.sum() == 2 * 4 * 21 - 2
    path = save_keypoints2d(kp, tmp_path / "kp2d.npz")
    for back in (load_keypoints2d(path), load_keypoints2d(path.read_bytes())):
        assert back.cameras == ("a", "b")
        np.testing.assert_array_equal(back.points, kp.points)
        np.testing.assert_array_equal(back.confidence, kp.confidence)
        np.testing.assert_array_equal(back.timestamps, kp.timestamps)
    no_ts = save_keypoints2d(Keypoints2D(("a", "b"), pts, conf), tmp_path / "b.npz")
    assert load_keypoints2d(no_ts).timestamps is None


def _write(path: Path, **arrays) -> Path:
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    "arrays, match",
    [
        (dict(cameras=np.array(["a"]), points=np.zeros((1, 3, 21, 2))), "missing key.*confidence"),
        (dict(cameras=np.array(["a", "b"]), points=np.zeros((1, 3, 21, 2)), confidence=np.ones((1, 3, 21))),
         r"'points' shape \(1, 3, 21, 2\), expected \(2, T, 21, 2\)"),
        (dict(cameras=np.array(["a"]), points=np.zeros((1, 3, 20, 2)), confidence=np.ones((1, 3, 20))), "'points' shape"),
        (dict(cameras=np.array(["a"]), points=np.zeros((1, 3, 21, 2)), confidence=np.ones((1, 4, 21))),
         r"confidence: shape \(1, 4, 21\)"),
        (dict(cameras=np.array(["a"]), points=np.zeros((1, 3, 21, 2)), confidence=np.full((1, 3, 21), 2.0)),
         r"outside \[0, 1\]"),
        (dict(cameras=np.array(["a", "a"]), points=np.zeros((2, 3, 21, 2)), confidence=np.ones((2, 3, 21))),
         r"duplicate names \['a'\]"),
        (dict(cameras=np.array([1, 2]), points=np.zeros((2, 3, 21, 2)), confidence=np.ones((2, 3, 21))),
         "expected a \\(C,\\) array of names"),
        (dict(cameras=np.array(["a"]), points=np.full((1, 3, 21, 2), np.inf), confidence=np.ones((1, 3, 21))),
         "infinite value"),
        (dict(cameras=np.array(["a"]), points=np.zeros((1, 3, 21, 2)), confidence=np.ones((1, 3, 21)),
              timestamps=np.array([0.0, 0.2, 0.1])), "not strictly increasing"),
    ],
)
def test_kp2d_bad_files_are_named(tmp_path, arrays, match) -> None:
    with pytest.raises(DemoFormatError, match=match):
        load_keypoints2d(_write(tmp_path / "kp2d.npz", **arrays))


def test_kp2d_unreadable_files(tmp_path) -> None:
    with pytest.raises(DemoFormatError, match="no such file"):
        load_keypoints2d(tmp_path / "absent.npz")
    with pytest.raises(DemoFormatError, match="not a readable .npz"):
        load_keypoints2d(b"garbage")
    np.save(tmp_path / "plain.npy", np.zeros(3))
    with pytest.raises(DemoFormatError, match="plain .npy array"):
        load_keypoints2d(tmp_path / "plain.npy")
    obj = tmp_path / "obj.npz"
    np.savez(obj, cameras=np.array(["a", None], dtype=object), points=np.zeros((2, 1, 21, 2)),
             confidence=np.ones((2, 1, 21)))
    with pytest.raises(DemoFormatError, match="'cameras'"):
        load_keypoints2d(obj)
