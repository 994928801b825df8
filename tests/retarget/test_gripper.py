"""Retargeting formula against hand-built hands whose gripper pose is known exactly."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from demodiffusion_core.errors import RetargetError
from demodiffusion_core.hand.io import load_release_npy
from demodiffusion_core.retarget.gripper import OTHER_TIPS, retarget
from demodiffusion_core.types import HandTrajectory, RetargetParams

EXACT = dict(smoothing="none", outlier_threshold=0.0)


def built_hand(R: np.ndarray, p: np.ndarray, half_width: float, depth: float = 0.1, variant: str = "all-fingers") -> np.ndarray:
    """One (21, 3) hand whose retargeted gripper frame is exactly (R, p).

    In the gripper frame the thumb tip sits at (0, +s, d) and the finger point at
    (0, -s, d): the bisector is z, the hand-plane normal is x, the closing axis y.
    """
    rng = np.random.default_rng(0)
    kp = p + rng.normal(0, 0.02, (21, 3))  # knuckles anywhere: the formula ignores them
    kp[0] = p
    kp[4] = p + R @ np.array([0.0, half_width, depth])
    finger = p + R @ np.array([0.0, -half_width, depth])
    if variant == "thumb-index":
        kp[8] = finger
    else:
        spread = R @ np.array([[0.03, 0, 0], [0.01, 0, 0.01], [-0.01, 0, 0.01], [-0.03, 0, -0.02]]).T
        kp[list(OTHER_TIPS)] = finger + spread.T  # offsets sum to zero: the mean is `finger`
    return kp


def as_traj(frames: list[np.ndarray] | np.ndarray, rate: float = 15.0) -> HandTrajectory:
    return HandTrajectory.from_keypoints(np.asarray(frames), rate_hz=rate)


@pytest.mark.parametrize("variant", ["all-fingers", "thumb-index"])
def test_pose_is_exact_for_built_hands(variant: str) -> None:
    rots = Rotation.random(12, random_state=1).as_matrix()
    pos = np.random.default_rng(2).uniform([0.3, -0.3, 0.1], [0.7, 0.3, 0.5], (12, 3))
    traj = as_traj([built_hand(R, p, 0.03, variant=variant) for R, p in zip(rots, pos)])
    offset = (0.01, -0.02, 0.05)
    out, report = retarget(traj, RetargetParams(variant=variant, tool_offset=offset, **EXACT))
    np.testing.assert_allclose(out.tcp_poses[:, :3, :3], rots, atol=1e-12)
    np.testing.assert_allclose(out.tcp_poses[:, :3, 3], pos + rots @ np.array(offset), atol=1e-12)
    np.testing.assert_allclose(out.tcp_poses[:, 3], np.tile([0, 0, 0, 1.0], (12, 1)))
    assert report.degenerate_frames == ()


def test_variant_changes_which_finger_counts() -> None:
    R, p = np.eye(3), np.array([0.5, 0.0, 0.3])
    kp = built_hand(R, p, 0.03, variant="all-fingers")
    kp[8] = p + np.array([0.0, 0.0, 0.1])  # index tip moved onto the approach axis
    traj = as_traj([kp, kp])
    all_fingers, _ = retarget(traj, RetargetParams(variant="all-fingers", **EXACT))
    thumb_index, _ = retarget(traj, RetargetParams(variant="thumb-index", **EXACT))
    assert not np.allclose(all_fingers.tcp_poses, thumb_index.tcp_poses)
    # thumb-index: B = (0, .03, .1), C = (0, 0, .1) -> width 0.03
    np.testing.assert_allclose(thumb_index.opening, 0.03 / 0.08)


def test_opening_normalized_and_closed_below_threshold() -> None:
    R, p = np.eye(3), np.array([0.5, 0.0, 0.3])
    widths = np.array([0.02, 0.06, 0.0639, 0.0641, 0.08, 0.12])
    traj = as_traj([built_hand(R, p, w / 2) for w in widths])
    out, _ = retarget(traj, RetargetParams(max_width=0.08, close_threshold=0.8, **EXACT))
    np.testing.assert_allclose(out.opening, np.clip(widths / 0.08, 0, 1), atol=1e-12)
    assert out.closed.tolist() == [True, True, True, False, False, False]
    np.testing.assert_allclose(out.gripper_closing, [1, 1, 1, 1 - 0.0641 / 0.08, 0, 0], atol=1e-12)


def test_collinear_frame_is_reported_and_interpolated() -> None:
    R0 = Rotation.from_euler("z", 0.0).as_matrix()
    R2 = Rotation.from_euler("z", 0.4).as_matrix()
    p = np.array([0.5, 0.0, 0.3])
    bad = built_hand(np.eye(3), p, 0.03)
    bad[4] = p + np.array([0, 0, 0.05])  # thumb on the line wrist -> finger point
    bad[list(OTHER_TIPS)] = p + np.array([0, 0, 0.1])
    traj = as_traj([built_hand(R0, p, 0.03), bad, built_hand(R2, p + 0.02, 0.03)])
    out, report = retarget(traj, RetargetParams(**EXACT))
    assert report.collinear_frames == (1,) and report.missing_frames == ()
    assert out.degenerate.tolist() == [False, True, False]
    assert np.all(np.isfinite(out.tcp_poses))
    np.testing.assert_allclose(out.tcp_poses[1, :3, :3], Rotation.from_euler("z", 0.2).as_matrix(), atol=1e-9)
    np.testing.assert_allclose(out.tcp_poses[1, :3, 3], p + 0.01, atol=1e-12)


def test_missing_keypoints_are_reported_not_nan() -> None:
    p = np.array([0.5, 0.0, 0.3])
    frames = np.stack([built_hand(np.eye(3), p + [0.01 * i, 0, 0], 0.03) for i in range(5)])
    frames[2, 4] = np.nan  # thumb tip lost in frame 2
    traj = as_traj(frames)
    out, report = retarget(traj, RetargetParams(max_gap_s=0.0, **EXACT))
    assert report.missing_frames == (2,)
    assert np.all(np.isfinite(out.tcp_poses)) and np.all(np.isfinite(out.opening))
    np.testing.assert_allclose(out.tcp_poses[2, :3, 3], p + [0.02, 0, 0], atol=1e-12)
    # with gap filling (the default 0.5 s) the same frame is interpolated and not degenerate
    filled, report = retarget(traj, RetargetParams(**EXACT))
    assert report.missing_frames == () and len(report.gaps.filled) == 1


def test_all_degenerate_raises() -> None:
    p = np.array([0.5, 0.0, 0.3])
    kp = np.tile(p, (21, 1)) + np.linspace(0, 0.1, 21)[:, None] * [0, 0, 1]  # every point on one line
    with pytest.raises(RetargetError, match="no frame defines a gripper pose"):
        retarget(as_traj([kp, kp]), RetargetParams(**EXACT))


def test_real_demo_matches_the_authors_formula(real_demo_path) -> None:
    """The release README's recipe, written independently: same rotations, positions."""
    kp = np.load(real_demo_path)
    traj, _ = load_release_npy(real_demo_path)
    out, report = retarget(traj, RetargetParams(tool_offset=(0, 0, -0.062), max_width=0.085, **EXACT))
    A, B, C = kp[:, 0], kp[:, 4], kp[:, [8, 12, 16, 20]].mean(axis=1)
    z = (C - A) + (B - A)
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = -np.cross(C - A, B - A)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    np.testing.assert_allclose(out.tcp_poses[:, :3, 0], x, atol=1e-12)
    np.testing.assert_allclose(out.tcp_poses[:, :3, 1], y, atol=1e-12)
    np.testing.assert_allclose(out.tcp_poses[:, :3, 2], z, atol=1e-12)
    np.testing.assert_allclose(out.tcp_poses[:, :3, 3], A - 0.062 * z, atol=1e-12)
    closing = 1 - np.clip(np.linalg.norm(B - C, axis=1) / 0.085, 0, 1)
    np.testing.assert_allclose(1 - out.opening, closing, atol=1e-12)
    assert report.degenerate_frames == ()


@pytest.mark.parametrize("smoothing", ["none", "ema", "zero-phase"])
def test_real_demo_is_well_formed(real_demo_path, smoothing: str) -> None:
    traj, _ = load_release_npy(real_demo_path)
    out, _ = retarget(traj, RetargetParams(smoothing=smoothing))
    assert out.num_frames == 282
    assert np.all(np.isfinite(out.tcp_poses))
    assert np.all((out.opening >= 0) & (out.opening <= 1))
    R = out.tcp_poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.tile(np.eye(3), (282, 1, 1)), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


def test_outlier_rejection_smooths_the_real_demo(real_demo_path) -> None:
    """The release demo has 6-8 cm single-frame glitches; rejecting them removes the jumps."""
    traj, _ = load_release_npy(real_demo_path)
    raw, _ = retarget(traj, RetargetParams(smoothing="none", outlier_threshold=0.0))
    clean, report = retarget(traj, RetargetParams(smoothing="none"))
    step = lambda r: np.linalg.norm(np.diff(r.tcp_poses[:, :3, 3], axis=0), axis=1).max()  # noqa: E731
    assert step(raw) > 0.07
    assert step(clean) < 0.5 * step(raw)
    assert len(report.outlier_frames) > 0
