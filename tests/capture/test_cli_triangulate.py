"""`demodiffusion triangulate`: rig JSON + kp2d.npz in, HandTrajectory .npz and one JSON object out."""
from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main
from demodiffusion_core.capture.keypoints2d import Keypoints2D, save_keypoints2d
from demodiffusion_core.capture.rig import save_rig
from demodiffusion_core.capture.synthetic_views import ViewCorruption, synthetic_views
from demodiffusion_core.capture.triangulation import triangulate
from demodiffusion_core.hand.io import load_npz
from demodiffusion_core.sim.capture_rig import rig_from_model
from demodiffusion_core.sim.scene import build_scene

FRAMES = 90


@pytest.fixture(scope="module")
def scene(real_demo_path, tmp_path_factory):
    """The real demo's first frames seen by the sim's 4 cameras, corrupted as in the issue."""
    folder = tmp_path_factory.mktemp("tri_cli")
    rig = rig_from_model(build_scene())
    truth = np.load(real_demo_path)[:FRAMES]
    det, _ = synthetic_views(rig, truth, ViewCorruption(), np.random.default_rng(0))
    return rig, det, truth, save_rig(rig, folder / "rig.json"), save_keypoints2d(det, folder / "kp2d.npz")


def run_json(capsys, *args: str) -> dict:
    assert main(list(args)) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1  # exactly one JSON object on stdout
    return json.loads(out)


def test_raw_triangulation_is_written_as_a_hand_trajectory(capsys, scene, tmp_path) -> None:
    rig, det, truth, rig_path, kp_path = scene
    out = tmp_path / "hand.npz"
    r = run_json(capsys, "triangulate", "--rig", str(rig_path), "--keypoints2d", str(kp_path), "--out", str(out),
                 "--no-filter", "--rate", "15", "--json")
    for key in ("frames", "valid_fraction", "reprojection_error_px", "seconds", "per_camera", "rate_hz"):
        assert key in r
    assert r["frames"] == FRAMES and r["rate_hz"] == 15.0 and r["filtered"] is False
    assert set(r["reprojection_error_px"]) >= {"median", "p95"}
    assert set(r["per_camera"]) == set(rig.names)
    hand, _ = load_npz(out)
    expected = triangulate(rig, det)  # the CLI writes exactly the core's raw result
    np.testing.assert_array_equal(hand.valid, expected.valid)
    np.testing.assert_array_equal(hand.keypoints[hand.valid], expected.points[expected.valid])
    assert np.isnan(hand.keypoints[~hand.valid]).all()
    assert r["valid_fraction"] == pytest.approx(hand.valid.mean())
    np.testing.assert_allclose(hand.timestamps, np.arange(FRAMES) / 15.0)
    err = np.linalg.norm(hand.keypoints - truth, axis=-1)[hand.valid]
    assert np.median(err) < 0.005


def test_filtering_removes_glitches_and_fills_gaps(capsys, scene, tmp_path) -> None:
    _, _, truth, rig_path, kp_path = scene
    raw_path, filt_path = tmp_path / "raw.npz", tmp_path / "filtered.npz"
    common = ["--rig", str(rig_path), "--keypoints2d", str(kp_path), "--json"]
    raw = run_json(capsys, "triangulate", *common, "--out", str(raw_path), "--no-filter")
    filt = run_json(capsys, "triangulate", *common, "--out", str(filt_path))
    assert filt["filtered"] is True and filt["filtering"]["smoothing"] == "zero-phase"
    assert filt["filtering"]["gaps_filled"] > 0
    assert filt["output_valid_fraction"] > raw["output_valid_fraction"]
    a, b = load_npz(raw_path)[0], load_npz(filt_path)[0]
    err_raw = np.linalg.norm(a.keypoints - truth, axis=-1)[a.valid]
    err_filt = np.linalg.norm(b.keypoints - truth, axis=-1)[b.valid]
    assert np.mean(err_filt > 0.03) < np.mean(err_raw > 0.03)


def test_rate_comes_from_the_timestamps(capsys, scene, tmp_path) -> None:
    _, det, _, rig_path, _ = scene
    ts = 100.0 + np.arange(FRAMES) / 30.0
    kp_path = save_keypoints2d(Keypoints2D(det.cameras, det.points, det.confidence, ts), tmp_path / "kp.npz")
    out = tmp_path / "hand.npz"
    r = run_json(capsys, "triangulate", "--rig", str(rig_path), "--keypoints2d", str(kp_path), "--out", str(out),
                 "--no-filter", "--hand", "left", "--json")
    assert r["rate_hz"] == pytest.approx(30.0)
    hand = load_npz(out)[0]
    np.testing.assert_allclose(hand.timestamps, ts)
    assert hand.handedness == "left"


def test_rig_cameras_without_detections_are_fine(capsys, scene, tmp_path) -> None:
    _, det, _, rig_path, _ = scene
    kp_path = save_keypoints2d(det.select(det.cameras[1:]), tmp_path / "kp3.npz")
    r = run_json(capsys, "triangulate", "--rig", str(rig_path), "--keypoints2d", str(kp_path),
                 "--out", str(tmp_path / "h.npz"), "--no-filter", "--json")
    assert r["cameras"] == list(det.cameras[1:]) and r["valid_fraction"] > 0.5


def test_cameras_missing_from_the_rig_exit_2(capsys, scene, tmp_path) -> None:
    _, det, _, rig_path, _ = scene
    renamed = Keypoints2D(("nowhere",) + det.cameras[1:], det.points, det.confidence)
    kp_path = save_keypoints2d(renamed, tmp_path / "kp.npz")
    out = tmp_path / "h.npz"
    assert main(["triangulate", "--rig", str(rig_path), "--keypoints2d", str(kp_path), "--out", str(out), "--json"]) == 2
    captured = capsys.readouterr()
    assert "cameras ['nowhere'] are not in the rig" in captured.err and captured.out == ""
    assert not out.exists()


@pytest.mark.parametrize(
    "args, match",
    [
        (["--threshold", "0"], "ransac_threshold_px"),
        (["--min-views", "1"], "min_views"),
        (["--rate", "-3"], "--rate"),
    ],
)
def test_bad_options_exit_2(capsys, scene, tmp_path, args, match) -> None:
    _, _, _, rig_path, kp_path = scene
    code = main(["triangulate", "--rig", str(rig_path), "--keypoints2d", str(kp_path),
                 "--out", str(tmp_path / "h.npz"), *args])
    assert code == 2 and match in capsys.readouterr().err


def test_bad_files_exit_2(capsys, scene, tmp_path) -> None:
    _, _, _, rig_path, kp_path = scene
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not an archive")
    assert main(["triangulate", "--rig", str(rig_path), "--keypoints2d", str(bad), "--out", str(tmp_path / "h.npz")]) == 2
    assert "not a readable .npz" in capsys.readouterr().err
    assert main(["triangulate", "--rig", str(tmp_path / "none.json"), "--keypoints2d", str(kp_path),
                 "--out", str(tmp_path / "h.npz")]) == 2
    assert "no such rig file" in capsys.readouterr().err


def test_a_rig_calibrated_in_millimetres_is_flagged(capsys, scene, tmp_path) -> None:
    """The same views with every camera position written in millimetres triangulate a hand
    1000x too large: the command still writes it, and warns naming the unit (issue 13)."""
    from dataclasses import replace

    from demodiffusion_core.capture.rig import CameraRig

    rig, _, _, rig_path, kp_path = scene
    cams = []
    for cam in rig.cameras:
        T = np.array(cam.T_world_cam)
        T[:3, 3] *= 1000.0
        cams.append(replace(cam, T_world_cam=T))
    mm_path = save_rig(CameraRig(tuple(cams), rig.world), tmp_path / "rig-mm.json")
    common = ["--keypoints2d", str(kp_path), "--no-filter", "--rate", "15", "--json"]
    ok = run_json(capsys, "triangulate", "--rig", str(rig_path), "--out", str(tmp_path / "m.npz"), *common)
    assert ok["warnings"] == []
    assert main(["triangulate", "--rig", str(mm_path), "--out", str(tmp_path / "mm.npz"), *common]) == 0
    captured = capsys.readouterr()
    r = json.loads(captured.out)
    assert len(r["warnings"]) == 1 and "millimetres" in r["warnings"][0]
    assert "warning:" in captured.err and "millimetres" in captured.err
    assert (tmp_path / "mm.npz").exists()
