"""Per-view hand estimators: the interface, MediaPipe (offline, on real frames), the
synthetic and the imported estimators."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import matplotlib
import numpy as np
import pytest

# MediaPipe is the default estimator and `make` installs it (DESIGN.md section 6): a
# missing install fails here rather than skipping.
from mediapipe.framework.formats import classification_pb2, landmark_pb2

from bench.mediapipe import drawn_hand
from demodiffusion_core.capture.keypoints2d import Keypoints2D, save_keypoints2d
from demodiffusion_core.capture.rig import Camera, CameraRig
from demodiffusion_core.capture.synthetic_views import ViewCorruption, synthetic_views
from demodiffusion_core.capture.video import VideoReader
from demodiffusion_core.errors import DemoDiffusionError, DemoFormatError, ValidationError
from demodiffusion_core.hand.estimators.base import FrameHandEstimator, HandDetection, ViewKeypoints
from demodiffusion_core.hand.estimators.imported import ImportedEstimator
from demodiffusion_core.hand.estimators.mediapipe import (
    MediaPipeConfig,
    MediaPipeEstimator,
    detection_from_result,
    landmarks_to_pixels,
    person_handedness,
)
from demodiffusion_core.hand.estimators.synthetic import SyntheticEstimator

#: A real photograph without a hand that ships with matplotlib.
PORTRAIT = Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"
FINGERS = slice(5, 21)  # index..pinky keypoints: where the drawing is unambiguous
TIPS = [8, 12, 16, 20]


# ------------------------------------------------------------------ interface


def test_view_keypoints_mark_no_hand_as_nan_with_zero_confidence() -> None:
    det = HandDetection(np.arange(42.0).reshape(21, 2), np.full(21, 0.9), "right", 0.9)
    vk = ViewKeypoints.from_detections([det, None, det])
    assert np.isnan(vk.points[1]).all() and (vk.confidence[1] == 0).all()
    assert vk.handedness == ("right", None, "right")
    np.testing.assert_array_equal(vk.detected, [True, False, True])
    assert vk.summary()["frames_with_hand"] == 2
    taken = vk.take(np.array([2, 1]))
    assert taken.handedness == ("right", None)
    # a NaN point never keeps a confidence
    pts = np.array(vk.points)
    pts[0, 3] = np.nan
    assert ViewKeypoints(pts, np.full((3, 21), 0.5), vk.handedness).confidence[0, 3] == 0
    with pytest.raises(ValidationError, match=r"points_px: shape \(20, 2\), expected \(21, 2\)"):
        HandDetection(np.zeros((20, 2)), np.ones(21), "right", 1.0)
    with pytest.raises(ValidationError, match="non-finite"):
        HandDetection(np.full((21, 2), np.nan), np.ones(21), "right", 1.0)
    with pytest.raises(ValidationError, match="'right' or 'left'"):
        HandDetection(np.zeros((21, 2)), np.ones(21), "Right", 1.0)
    with pytest.raises(ValidationError, match="one per frame"):
        ViewKeypoints(np.zeros((2, 21, 2)), np.ones((2, 21)), ("right",))


class BrightSpot(FrameHandEstimator):
    """A toy per-frame estimator: all 21 keypoints at the brightest pixel, no hand on a
    uniform frame (exercises the base class's estimate_video)."""

    name = "bright-spot"

    def estimate(self, frame_rgb):
        grey = frame_rgb.sum(axis=-1)
        if grey.max() == grey.min():
            return None
        y, x = np.unravel_index(np.argmax(grey), grey.shape)
        return HandDetection(np.tile([x, y], (21, 1)), np.ones(21), "left", 1.0)


def test_frame_estimator_base_runs_every_frame_in_order() -> None:
    frames = []
    for i in range(4):
        f = np.zeros((10, 12, 3), np.uint8)
        if i != 2:
            f[i + 1, 2 * i] = 255
        frames.append(f)
    done = []
    vk = BrightSpot().estimate_video(iter(frames), progress=done.append)
    assert done == [1, 2, 3, 4]
    np.testing.assert_array_equal(vk.detected, [True, True, False, True])
    np.testing.assert_array_equal(vk.points[3, 0], [6, 4])
    assert vk.handedness == ("left", "left", None, "left")
    with pytest.raises(ValidationError, match=r"frame 1: shape \(10, 12\)"):
        BrightSpot().estimate_video([frames[0], frames[1][..., 0]])


# ------------------------------------------------------------------ MediaPipe: conversion


def _landmarks(xy: np.ndarray) -> landmark_pb2.NormalizedLandmarkList:
    out = landmark_pb2.NormalizedLandmarkList()
    for x, y in xy:
        out.landmark.add(x=float(x), y=float(y), z=0.0)
    return out


def _label(label: str, score: float) -> classification_pb2.ClassificationList:
    out = classification_pb2.ClassificationList()
    out.classification.add(index=0, score=score, label=label)
    return out


def test_landmarks_to_pixels_scales_by_width_and_height() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 1, (21, 2))
    xy[3] = [1.05, 0.5]  # extrapolated past the right border
    px, inside = landmarks_to_pixels(_landmarks(xy).landmark, 640, 480)
    np.testing.assert_allclose(px[:, 0], xy[:, 0] * 640, rtol=1e-6)  # float32 protobuf fields
    np.testing.assert_allclose(px[:, 1], xy[:, 1] * 480, rtol=1e-6)
    assert not inside[3] and inside[np.arange(21) != 3].all()
    with pytest.raises(DemoDiffusionError, match="expected 21"):
        landmarks_to_pixels(_landmarks(xy[:20]).landmark, 640, 480)


def test_handedness_is_unmirrored_and_the_requested_hand_is_picked() -> None:
    assert person_handedness("Left", mirrored=False) == "right"
    assert person_handedness("Left", mirrored=True) == "left"
    a, b = np.full((21, 2), 0.25), np.full((21, 2), 0.75)
    b[0] = [1.2, 0.75]
    lms = [_landmarks(a), _landmarks(b)]
    labels = [_label("Left", 0.7), _label("Right", 0.95)]  # MediaPipe's selfie labels
    right = detection_from_result(lms, labels, 640, 480, hand="right", mirrored=False)
    assert right.handedness == "right" and right.score == pytest.approx(0.7)
    np.testing.assert_allclose(right.points_px, np.full((21, 2), [160, 120]), rtol=1e-6)
    left = detection_from_result(lms, labels, 640, 480, hand="left", mirrored=False)
    np.testing.assert_allclose(left.points_px[1], [480, 360], rtol=1e-6)
    assert left.confidence[0] == pytest.approx(0.95 / 2) and left.confidence[1] == pytest.approx(0.95)
    best = detection_from_result(lms, labels, 640, 480, hand=None, mirrored=False)
    assert best.handedness == "left"  # the higher score
    mirrored = detection_from_result(lms, labels, 640, 480, hand="right", mirrored=True)
    assert mirrored.score == pytest.approx(0.95)
    assert detection_from_result(lms[:1], labels[:1], 640, 480, hand="left", mirrored=False) is None
    assert detection_from_result(None, None, 640, 480, hand="right", mirrored=False) is None


# ------------------------------------------------------------------ MediaPipe: real frames


@pytest.fixture(scope="module")
def mediapipe() -> MediaPipeEstimator:
    with MediaPipeEstimator(MediaPipeConfig(hand=None)) as est:
        yield est


def test_mediapipe_finds_no_hand_in_blank_noise_and_a_portrait(mediapipe) -> None:
    rng = np.random.default_rng(0)
    assert mediapipe.estimate(np.zeros((480, 640, 3), np.uint8)) is None
    assert mediapipe.estimate(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)) is None
    photo = cv2.cvtColor(cv2.imread(str(PORTRAIT)), cv2.COLOR_BGR2RGB)  # matplotlib's sample data
    assert mediapipe.estimate(photo) is None
    with pytest.raises(ValidationError, match="expected uint8"):
        mediapipe.estimate(np.zeros((48, 64, 3), np.float32))


@pytest.mark.parametrize("scale,center", [(0.8, (320, 300)), (0.6, (450, 280))])
def test_mediapipe_locates_a_drawn_right_hand(mediapipe, scale, center) -> None:
    image, drawn = drawn_hand(scale=scale, center=center)
    det = mediapipe.estimate(image)
    assert det is not None
    assert det.handedness == "right"  # MediaPipe says "Left": the labels are unmirrored
    err = np.linalg.norm(det.points_px - drawn, axis=1)
    hand_px = np.ptp(drawn[:, 1])
    assert np.max(err[FINGERS]) < 0.1 * hand_px, err.round(1)
    assert np.max(err[TIPS]) < 0.05 * hand_px, err.round(1)
    assert 0.5 < det.score <= 1 and np.all(det.confidence > 0)

    flipped = mediapipe.estimate(np.ascontiguousarray(image[:, ::-1]))
    assert flipped is not None and flipped.handedness == "left"
    mirrored = np.stack([640 - drawn[:, 0], drawn[:, 1]], axis=1)
    assert np.max(np.linalg.norm(flipped.points_px[TIPS] - mirrored[TIPS], axis=1)) < 0.05 * hand_px
    right_only = MediaPipeEstimator(MediaPipeConfig(hand="right"))
    assert right_only.estimate(np.ascontiguousarray(image[:, ::-1])) is None
    right_only.close()


def test_mediapipe_on_a_video_file_with_and_without_the_hand(mediapipe, tmp_path: Path) -> None:
    path = tmp_path / "hand.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (640, 480))
    truth = []
    for i in range(8):
        if 3 <= i < 5:  # the hand leaves the picture
            writer.write(np.full((480, 640, 3), 200, np.uint8))
            truth.append(None)
            continue
        image, drawn = drawn_hand(center=(280 + 8 * i, 300))
        writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        truth.append(drawn)
    writer.release()
    with VideoReader(path) as reader:
        done = []
        vk = mediapipe.estimate_video(reader.frames(), progress=done.append, view="cam")
    assert done == list(range(1, 9))
    np.testing.assert_array_equal(vk.detected, [t is not None for t in truth])
    assert np.isnan(vk.points[3:5]).all() and (vk.confidence[3:5] == 0).all()
    for i, drawn in enumerate(truth):
        if drawn is not None:
            assert np.max(np.linalg.norm(vk.points[i, TIPS] - drawn[TIPS], axis=1)) < 15
    assert vk.handedness[0] == "right"


# ------------------------------------------------------------------ synthetic and imported


def _rig() -> CameraRig:
    cams = []
    for i, x in enumerate((-0.4, 0.4)):
        T = np.eye(4)
        T[:3, 3] = [x, 0.0, -1.0]
        cams.append(Camera(f"c{i}", 640, 480, [[600, 0, 319.5], [0, 600, 239.5], [0, 0, 1]], np.zeros(5), T))
    return CameraRig(tuple(cams))


def _truth(n: int = 10) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform(-0.1, 0.1, (n, 21, 3)) + [0.0, 0.0, 0.5]


def test_synthetic_estimator_reuses_synthetic_views() -> None:
    rig, truth = _rig(), _truth()
    corruption = ViewCorruption(noise_px=1.0, outlier_rate=0.2, dropout_rate=0.1)
    est = SyntheticEstimator(rig, truth, corruption, np.random.default_rng(7))
    ref, mask = synthetic_views(rig, truth, corruption, np.random.default_rng(7))
    vk = est.estimate_video([None] * 10, view="c1")
    np.testing.assert_array_equal(vk.points, ref.points[1])
    np.testing.assert_array_equal(est.truth.outlier, mask.outlier)
    # correct detections are the camera's projection plus ~1 px noise
    good = mask.correct[1]
    proj = rig.camera("c1").project(truth)
    err = np.linalg.norm(vk.points[good] - proj[good], axis=-1)
    assert 0.5 < np.median(err) < 2.0
    assert est.needs_pixels is False
    with pytest.raises(ValidationError, match="keypoints for 10 frames but its video has 11"):
        est.estimate_video([None] * 11, view="c0")
    with pytest.raises(ValidationError, match="no keypoints for view 'c9'"):
        est.estimate_video([None] * 10, view="c9")


def test_imported_kp2d_npz_and_per_view_files(tmp_path: Path) -> None:
    rig, truth = _rig(), _truth()
    kp, _ = synthetic_views(rig, truth, ViewCorruption(), np.random.default_rng(1))
    npz = save_keypoints2d(kp, tmp_path / "kp2d.npz")
    est = ImportedEstimator(npz, handedness="left")
    vk = est.estimate_video([None] * 10, view="c0")
    np.testing.assert_array_equal(vk.points, kp.points[0])
    np.testing.assert_array_equal(vk.confidence, kp.confidence[0])
    assert set(vk.handedness) <= {"left", None}

    folder = tmp_path / "views"
    folder.mkdir()
    pts3 = np.concatenate([kp.points[0], kp.confidence[0][..., None]], axis=-1)
    np.save(folder / "c0.npy", pts3)  # (T, 21, 3): x, y, confidence
    frames = [None if t == 2 else [None if np.isnan(p[0]) else [float(p[0]), float(p[1])] for p in kp.points[1][t]]
              for t in range(7)]  # a different length: each file matches its own video
    (folder / "c1.json").write_text(json.dumps({"points": frames, "handedness": "right"}))
    est = ImportedEstimator(folder)
    c0 = est.estimate_video([None] * 10, view="c0")
    np.testing.assert_array_equal(c0.points, kp.points[0])
    np.testing.assert_allclose(c0.confidence, kp.confidence[0])
    c1 = est.estimate_video([None] * 7, view="c1")
    assert np.isnan(c1.points[2]).all() and c1.handedness[2] is None
    seen = np.isfinite(kp.points[1][:7]).all(axis=-1)
    seen[2] = False
    np.testing.assert_array_equal(c1.confidence > 0, seen)  # confidence 1 where seen, 0 elsewhere
    np.testing.assert_allclose(c1.points[seen], kp.points[1][:7][seen])


def test_imported_bad_files_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(DemoFormatError, match="no such keypoints file"):
        ImportedEstimator(tmp_path / "nope.npz")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DemoFormatError, match="no NAME.npy or NAME.json"):
        ImportedEstimator(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    np.save(bad / "c0.npy", np.zeros((5, 20, 2)))
    with pytest.raises(DemoFormatError, match=r"shape \(5, 20, 2\), expected \(T, 21, 2\) or \(T, 21, 3\)"):
        ImportedEstimator(bad)
    np.save(bad / "c0.npy", np.zeros((5, 21, 2)))
    (bad / "c0.json").write_text("{}")
    with pytest.raises(DemoFormatError, match="both .npy and .json"):
        ImportedEstimator(bad)
    (bad / "c0.json").unlink()
    (bad / "c1.json").write_text(json.dumps({"points": [[[1, 2]] * 20]}))
    with pytest.raises(DemoFormatError, match=r"points\[0\] is not a list of 21"):
        ImportedEstimator(bad)
    (bad / "c1.json").write_text("not json")
    with pytest.raises(DemoFormatError, match="not readable JSON"):
        ImportedEstimator(bad)
    kp = Keypoints2D(("c0",), np.zeros((1, 3, 21, 2)), np.ones((1, 3, 21)))
    npz = save_keypoints2d(kp, tmp_path / "k.npz")
    with pytest.raises(ValidationError, match="keypoints for 3 frames but its video has 4"):
        ImportedEstimator(npz).estimate_video(iter([None] * 4), view="c0")


def test_mediapipe_benchmark_runs_and_finds_the_drawn_hand() -> None:
    from bench import mediapipe as bench_mediapipe

    r = bench_mediapipe.run(repeats=1, frames=3)
    for key in ("hand", "hand_1"):
        assert r[key]["static_detected"] == r[key]["video_detected"] == 3
    for key in ("blank", "noise"):
        assert r[key]["static_detected"] == r[key]["video_detected"] == 0
    assert all(r[k]["static_fps"] > 0 and r[k]["video_fps"] > 0 for k, _, _ in bench_mediapipe.ROWS)
    assert "hand_1 (max 1 hands)" in bench_mediapipe.describe(r)
