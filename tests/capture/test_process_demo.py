"""process_demo end to end on synthetic ground truth: videos written to disk, keypoints
projected from a known hand trajectory through the simulation's capture cameras."""
from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from app.cli import main  # noqa: E402
from demodiffusion_core.capture.keypoints2d import load_keypoints2d, save_keypoints2d  # noqa: E402
from demodiffusion_core.capture.process import ProcessConfig, process_demo  # noqa: E402
from tests.capture.stereo import DEPTH_M, stereo_hand_frames, stereo_rig  # noqa: E402
from demodiffusion_core.capture.rig import CameraRig, save_rig  # noqa: E402
from demodiffusion_core.capture.synthetic_views import ViewCorruption, synthetic_views  # noqa: E402
from demodiffusion_core.capture.video import SyncError, VideoError  # noqa: E402
from demodiffusion_core.errors import ValidationError  # noqa: E402
from demodiffusion_core.hand.estimators.imported import ImportedEstimator  # noqa: E402
from demodiffusion_core.hand.estimators.synthetic import SyntheticEstimator  # noqa: E402
from demodiffusion_core.hand.io import load_npz  # noqa: E402
from demodiffusion_core.sim.capture_rig import rig_from_model  # noqa: E402
from demodiffusion_core.sim.human import synthesize_demo  # noqa: E402
from demodiffusion_core.sim.scene import build_scene  # noqa: E402
from demodiffusion_core.sim.tasks import make_task  # noqa: E402

W, H = 640, 480
FPS = 15.0
FRAMES = 60
RAW = ProcessConfig(filtering=None)


@pytest.fixture(scope="module")
def world() -> tuple[CameraRig, np.ndarray, dict[str, np.ndarray]]:
    """The capture rig (at 640x480), the true keypoints of a synthetic human demo
    (60 frames at 15 Hz) and one rendered background image per camera."""
    demo = synthesize_demo(make_task("close_laptop"), rng=np.random.default_rng(0))
    truth = np.array(demo.clean_keypoints[40:40 + FRAMES])
    model = build_scene()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    rig = rig_from_model(model, data, width=W, height=H)
    backgrounds = {}
    try:
        renderer = mujoco.Renderer(model, H, W)
    except Exception:  # pragma: no cover - no OpenGL: plain frames (the estimators here ignore pixels)
        backgrounds = {c: np.full((H, W, 3), 90, np.uint8) for c in rig.names}
    else:
        with renderer:
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            for cam in rig.names:
                renderer.update_scene(data, camera=cam)
                backgrounds[cam] = renderer.render().copy()
    return rig, truth, backgrounds


def _write_video(path: Path, background: np.ndarray, uv: np.ndarray, fps: float) -> Path:
    """An MJPG .avi: the background with the hand's keypoints drawn at `uv` (T, 21, 2)."""
    h, w = background.shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened()
    for frame_uv in uv:
        img = cv2.cvtColor(background, cv2.COLOR_RGB2BGR)
        for u, v in frame_uv[np.isfinite(frame_uv).all(axis=1)]:
            cv2.circle(img, (int(u), int(v)), 2, (40, 200, 255), -1)
        writer.write(img)
    writer.release()
    return path


@pytest.fixture(scope="module")
def videos(world, tmp_path_factory) -> dict[str, Path]:
    """One 60-frame 15 fps video per camera showing the true keypoints, shared by the tests."""
    rig, truth, bg = world
    folder = tmp_path_factory.mktemp("videos")
    return {cam.name: _write_video(folder / f"{cam.name}.avi", bg[cam.name], cam.project(truth), FPS)
            for cam in rig.cameras}


def _errors_mm(traj, truth: np.ndarray) -> np.ndarray:
    return 1000 * np.linalg.norm(traj.keypoints - truth, axis=-1)[traj.valid]


def test_imported_keypoints_from_known_trajectory_recover_it(world, videos, tmp_path: Path) -> None:
    rig, truth, _ = world
    kp2d, truth_mask = synthetic_views(rig, truth, ViewCorruption(), np.random.default_rng(1))
    kp_file = save_keypoints2d(kp2d, tmp_path / "kp2d.npz")
    with ImportedEstimator(kp_file) as est:
        traj, report = process_demo(rig, videos, est, RAW)
    assert traj.num_frames == FRAMES
    np.testing.assert_allclose(traj.timestamps, np.arange(FRAMES) / FPS, atol=1e-6)
    assert traj.rate_hz == pytest.approx(FPS)
    err = _errors_mm(traj, truth)
    assert np.median(err) < 5.0
    assert np.mean(err > 30) < 0.02
    # keypoints no correct view saw (fewer than 2 correct detections) are mostly flagged invalid
    hidden = truth_mask.correct_views < 2
    assert (~traj.valid[hidden]).mean() >= 0.8
    # the synchronized detections are exactly the imported ones
    np.testing.assert_array_equal(report.keypoints2d.points, kp2d.points)
    assert report.sync.identity
    assert report.filtering is None

    # the default filter (outliers, gaps, zero-phase) keeps the error at a few mm
    with ImportedEstimator(kp_file) as est:
        filtered, freport = process_demo(rig, videos, est)
    assert np.median(_errors_mm(filtered, truth)) < 5.0
    assert filtered.valid.mean() >= traj.valid.mean()
    assert freport.filtering["smoothing"] == "zero-phase"


def test_synthetic_estimator_matches_synthetic_views(world, videos) -> None:
    rig, truth, _ = world
    est = SyntheticEstimator(rig, truth, ViewCorruption(), np.random.default_rng(1))
    kp2d, _ = synthetic_views(rig, truth, ViewCorruption(), np.random.default_rng(1))
    np.testing.assert_array_equal(est.keypoints2d.points, kp2d.points)
    calls: list[tuple[float, str]] = []
    traj, report = process_demo(rig, videos, est, RAW, progress=lambda f, m: calls.append((f, m)))
    assert np.median(_errors_mm(traj, truth)) < 5.0
    fractions = [f for f, _ in calls]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0 and fractions[0] < 0.1
    assert {v["timestamp_source"] for v in report.views.values()} == {"container"}


def test_views_with_different_frame_counts_sync_by_timestamp(world, tmp_path: Path) -> None:
    """One camera ran at 30 fps (twice the frames, odd frames showing the hand elsewhere),
    another recorded 3 frames more than the rest: sync by time keeps the right frames."""
    rig, truth, bg = world
    fast, long_ = rig.names[0], rig.names[1]
    clean, _ = synthetic_views(rig, truth, ViewCorruption(noise_px=0.5, outlier_rate=0, dropout_rate=0),
                               np.random.default_rng(2))
    folder = tmp_path / "kp"
    folder.mkdir()
    for c, name in enumerate(rig.names):
        pts = np.array(clean.points[c])
        if name == fast:
            doubled = np.repeat(pts, 2, axis=0)
            doubled[1::2] += 25.0  # between-frame samples that would spoil the result if used
            pts = doubled
        if name == long_:
            pts = np.concatenate([pts, pts[-3:] + 40.0])
        np.save(folder / f"{name}.npy", pts)
    videos = {}
    for cam in rig.cameras:
        n = {fast: 2 * FRAMES, long_: FRAMES + 3}.get(cam.name, FRAMES)
        fps = 2 * FPS if cam.name == fast else FPS
        videos[cam.name] = _write_video(tmp_path / f"{cam.name}.avi", bg[cam.name], np.full((n, 21, 2), np.nan), fps)
    traj, report = process_demo(rig, videos, ImportedEstimator(folder), RAW)
    assert traj.num_frames == FRAMES
    np.testing.assert_array_equal(report.sync.indices[fast], 2 * np.arange(FRAMES))
    assert report.sync.unused == {fast: FRAMES, long_: 3, rig.names[2]: 0, rig.names[3]: 0}
    assert any(long_ in n and "3 of its 63" in n for n in report.notes)
    assert np.max(_errors_mm(traj, truth)) < 5.0


def test_views_that_disagree_too_much_are_rejected(world, videos, tmp_path: Path) -> None:
    rig, truth, bg = world
    short = rig.names[2]
    videos = {**videos, short: _write_video(tmp_path / "short.avi", bg[short], rig.camera(short).project(truth[:40]), FPS)}
    kp2d, _ = synthetic_views(rig, truth, ViewCorruption(), np.random.default_rng(3))
    folder = tmp_path / "kp"
    folder.mkdir()
    for c, name in enumerate(rig.names):
        np.save(folder / f"{name}.npy", kp2d.points[c][: 40 if name == short else FRAMES])
    with pytest.raises(SyncError) as info:
        process_demo(rig, videos, ImportedEstimator(folder), RAW)
    msg = str(info.value)
    assert f"{short}: 40 frames" in msg and f"{rig.names[0]}: 60 frames" in msg and "outside the common span" in msg


def test_bad_inputs_give_clear_errors(world, videos, tmp_path: Path) -> None:
    rig, truth, bg = world
    kp2d, _ = synthetic_views(rig, truth, ViewCorruption(), np.random.default_rng(4))
    kp_file = save_keypoints2d(kp2d, tmp_path / "kp2d.npz")
    est = ImportedEstimator(kp_file)
    corrupt = tmp_path / "corrupt.avi"
    corrupt.write_bytes(b"RIFF" + os.urandom(4000))
    with pytest.raises(VideoError, match="corrupt.avi"):
        process_demo(rig, {**videos, rig.names[0]: corrupt}, est, RAW)
    with pytest.raises(VideoError, match="no such video"):
        process_demo(rig, {**videos, rig.names[0]: tmp_path / "missing.mp4"}, est, RAW)
    with pytest.raises(ValidationError, match="not cameras of the rig"):
        process_demo(rig, {**videos, "cam_x": videos[rig.names[0]]}, est, RAW)
    with pytest.raises(ValidationError, match="at least 2 views"):
        process_demo(rig, {rig.names[0]: videos[rig.names[0]]}, est, RAW)
    small = _write_video(tmp_path / "small.avi", cv2.resize(bg[rig.names[1]], (160, 120)), np.full((FRAMES, 21, 2), np.nan), FPS)
    with pytest.raises(ValidationError, match="160x120 but the rig's camera is 640x480"):
        process_demo(rig, {**videos, rig.names[1]: small}, est, RAW)
    longer = _write_video(tmp_path / "longer.avi", bg[rig.names[2]], np.full((FRAMES + 5, 21, 2), np.nan), FPS)
    with pytest.raises(ValidationError, match="keypoints for 60 frames but its video has 65"):
        process_demo(rig, {**videos, rig.names[2]: longer}, est, RAW)


def test_cli_process_demo_writes_hand_and_report(world, videos, tmp_path: Path, capsys) -> None:
    rig, truth, _ = world
    rig_path = save_rig(rig, tmp_path / "rig.json")
    kp2d, _ = synthetic_views(rig, truth, ViewCorruption(), np.random.default_rng(5))
    kp_file = save_keypoints2d(kp2d, tmp_path / "in_kp2d.npz")
    argv = ["process-demo", "--rig", str(rig_path), "--out", str(tmp_path / "out"), "--estimator", "imported",
            "--keypoints2d", str(kp_file), "--no-filter", "--json"]
    for name, path in videos.items():
        argv += ["--video", f"{name}={path}"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == FRAMES and result["valid_fraction"] > 0.8
    assert result["warnings"] == []  # a hand of the right size within the robot's reach
    traj, _ = load_npz(result["hand"])
    assert np.median(_errors_mm(traj, truth)) < 5.0
    report = json.loads(Path(result["report"]).read_text())
    assert report["sync"]["frames"] == FRAMES and set(report["views"]) == set(rig.names)
    np.testing.assert_array_equal(load_keypoints2d(result["keypoints2d"]).points, kp2d.points)

    assert main(argv + ["--video", "nonsense"]) == 2
    assert "expected NAME=VALUE" in capsys.readouterr().err


def test_cli_process_demo_with_mediapipe_on_a_drawn_stereo_pair(tmp_path: Path, capsys) -> None:
    """MediaPipe end to end: two parallel cameras 0.8 m apart (f = 600 px) film a drawn
    hand at a disparity of 160 px, so the hand lies at depth Z = f B / d = 3.0 m."""
    rig_path = save_rig(stereo_rig(), tmp_path / "rig.json")
    argv = ["process-demo", "--rig", str(rig_path), "--out", str(tmp_path / "out"), "--no-filter", "--json"]
    for name, images in stereo_hand_frames(6, drift_px=3.0).items():
        path = tmp_path / f"{name}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (640, 480))
        for image in images:
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        writer.release()
        argv += ["--video", f"{name}={path}"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["views"] == {"c0": {"frames": 6, "frames_with_hand": 6}, "c1": {"frames": 6, "frames_with_hand": 6}}
    traj, _ = load_npz(result["hand"])
    assert traj.valid[:, [8, 12, 16, 20]].mean() > 0.9
    depth = traj.keypoints[..., 2][traj.valid]
    assert np.median(depth) == pytest.approx(DEPTH_M, rel=0.03)
    assert np.all(np.abs(depth - DEPTH_M) < 0.1 * DEPTH_M)
    assert result["reprojection_error_px"]["median"] < 3.0
    assert result["warnings"] == []  # the drawn hand has a hand's size (8-9 cm palm)


def test_cli_offset_aligns_a_camera_that_started_late(world, videos, tmp_path: Path, capsys) -> None:
    """One camera started 3 frames (0.2 s) late: its file's frame k shows true frame
    k + 3. With --offset NAME=0.2 the views sync on the common clock."""
    rig, truth, bg = world
    late = rig.names[3]
    clean, _ = synthetic_views(rig, truth, ViewCorruption(noise_px=0.5, outlier_rate=0, dropout_rate=0),
                               np.random.default_rng(6))
    folder = tmp_path / "kp"
    folder.mkdir()
    for c, name in enumerate(rig.names):
        np.save(folder / f"{name}.npy", clean.points[c][3:] if name == late else clean.points[c])
    late_video = _write_video(tmp_path / "late.avi", bg[late], rig.camera(late).project(truth[3:]), FPS)
    argv = ["process-demo", "--rig", str(save_rig(rig, tmp_path / "rig.json")), "--out", str(tmp_path / "out"),
            "--estimator", "imported", "--keypoints2d", str(folder), "--no-filter", "--json",
            "--offset", f"{late}=0.2"]
    for name, path in {**videos, late: late_video}.items():
        argv += ["--video", f"{name}={path}"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    traj, _ = load_npz(result["hand"])
    assert traj.num_frames == FRAMES - 3
    assert traj.timestamps[0] == pytest.approx(0.2)
    assert np.max(_errors_mm(traj, truth[3:])) < 5.0
    assert main(argv[:-2] + ["--offset", f"{late}=soon"]) == 2
    assert "expected NAME=SECONDS" in capsys.readouterr().err
