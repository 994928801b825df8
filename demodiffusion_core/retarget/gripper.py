"""Kinematic retargeting of a hand to a two-finger gripper (DESIGN.md section 2).

With A the wrist, B the thumb tip and C the mean of the other four fingertips (the
index tip alone in the "thumb-index" variant):

    z = normalize((C - A) + (B - A))        approach axis
    x = normalize(-(C - A) x (B - A))       normal of the hand plane
    y = z x x                               closing axis, along B - C
    p = A + R @ tool_offset                 TCP position
    opening = clip(|B - C| / max_width, 0, 1), closed = opening < close_threshold

The axes match the Panda's `panda_hand_tcp` frame (approach z, fingers along y).
Frames where A, B, C are missing or nearly collinear have no defined rotation: they
are reported and their pose is interpolated from the nearest good frames, never set to
NaN or to an arbitrary rotation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from demodiffusion_core.errors import RetargetError
from demodiffusion_core.hand.filtering import GapReport, HandFilter
from demodiffusion_core.types import HandTrajectory, RetargetedTrajectory, RetargetParams

WRIST, THUMB_TIP, INDEX_TIP = 0, 4, 8
OTHER_TIPS = (8, 12, 16, 20)
#: Frames where the angle between A->B and A->C is below this are collinear.
COLLINEAR_DEG = 5.0


@dataclass(frozen=True)
class RetargetReport:
    """What retargeting noticed.

    Attributes:
        missing_frames: frames where a keypoint the variant needs is invalid.
        collinear_frames: frames where wrist, thumb tip and finger tips are collinear.
        gaps: the keypoint gaps found (and the short ones interpolated).
        outlier_frames: frames where at least one keypoint was rejected as an outlier.
    """

    missing_frames: tuple[int, ...]
    collinear_frames: tuple[int, ...]
    gaps: GapReport
    outlier_frames: tuple[int, ...] = ()

    @property
    def degenerate_frames(self) -> tuple[int, ...]:
        return tuple(sorted(set(self.missing_frames) | set(self.collinear_frames)))


def finger_points(keypoints: np.ndarray, variant: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A (wrist), B (thumb tip), C (finger tip or mean of tips), each (T, 3)."""
    tips = (INDEX_TIP,) if variant == "thumb-index" else OTHER_TIPS
    return keypoints[:, WRIST], keypoints[:, THUMB_TIP], keypoints[:, list(tips)].mean(axis=1)


def gripper_frames(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation of the gripper for each frame, and which frames define one.

    Args:
        A, B, C: (T, 3) wrist, thumb tip, finger point in metres.

    Returns:
        R: (T, 3, 3) rotations with columns x, y, z (identity where undefined).
        ok: (T,) bool, False where the points are missing or collinear.
    """
    u, v = C - A, B - A
    normal = -np.cross(u, v)
    approach = u + v
    with np.errstate(invalid="ignore", divide="ignore"):
        sin_angle = np.linalg.norm(normal, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
        ok = np.isfinite(sin_angle) & (sin_angle > np.sin(np.radians(COLLINEAR_DEG)))
        ok &= np.linalg.norm(approach, axis=-1) > 1e-9
        z = approach / np.linalg.norm(approach, axis=-1, keepdims=True)
        x = normal / np.linalg.norm(normal, axis=-1, keepdims=True)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=-1)
    R[~ok] = np.eye(3)
    return R, ok


def _interpolate_bad(poses: np.ndarray, opening: np.ndarray, ok: np.ndarray) -> None:
    """In place: poses and openings of frames where `ok` is False, from the good ones.

    Positions and openings interpolate linearly, rotations by slerp; before the first
    and after the last good frame they are held.
    """
    good = np.flatnonzero(ok)
    bad = np.flatnonzero(~ok)
    if len(bad) == 0:
        return
    t_bad = np.clip(bad, good[0], good[-1]).astype(np.float64)
    for c in range(3):
        poses[bad, c, 3] = np.interp(t_bad, good, poses[good, c, 3])
    opening[bad] = np.interp(t_bad, good, opening[good])
    if len(good) == 1:
        poses[bad, :3, :3] = poses[good[0], :3, :3]
    else:
        slerp = Slerp(good.astype(np.float64), Rotation.from_matrix(poses[good, :3, :3]))
        poses[bad, :3, :3] = slerp(t_bad).as_matrix()


def retarget(traj: HandTrajectory, params: RetargetParams | None = None) -> tuple[RetargetedTrajectory, RetargetReport]:
    """Turn a hand trajectory into TCP poses and gripper commands.

    Args:
        traj: T frames of 21 keypoints in the robot base frame.
        params: variant, gripper width, threshold, tool offset and filter.

    Returns:
        The retargeted trajectory (T frames) and a report of degenerate frames.

    Raises:
        RetargetError: no frame at all defines a gripper pose.
    """
    params = params or RetargetParams()
    smoothed, outliers, gaps = HandFilter.of(params).clean(traj)

    needed = [WRIST, THUMB_TIP] + ([INDEX_TIP] if params.variant == "thumb-index" else list(OTHER_TIPS))
    present = smoothed.valid[:, needed].all(axis=1)
    A, B, C = finger_points(smoothed.keypoints, params.variant)
    R, frame_ok = gripper_frames(A, B, C)
    ok = present & frame_ok
    if not ok.any():
        raise RetargetError(
            f"no frame defines a gripper pose: {int((~present).sum())} of {traj.num_frames} frames lack the "
            f"wrist, thumb tip or finger tips, the rest are collinear; expected at least one well-formed hand"
        )

    poses = np.tile(np.eye(4), (traj.num_frames, 1, 1))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = np.where(ok[:, None], A, 0.0)  # the wrist; bad frames filled next
    opening = np.where(ok, np.linalg.norm(B - C, axis=-1) / params.max_width, 0.0)
    opening = np.clip(np.nan_to_num(opening), 0.0, 1.0)
    _interpolate_bad(poses, opening, ok)
    poses[:, :3, 3] += poses[:, :3, :3] @ np.asarray(params.tool_offset)

    result = RetargetedTrajectory(
        tcp_poses=poses,
        opening=opening,
        closed=opening < params.close_threshold,
        degenerate=~ok,
        timestamps=traj.timestamps,
        rate_hz=traj.rate_hz,
        params=params,
    )
    report = RetargetReport(
        missing_frames=tuple(int(i) for i in np.flatnonzero(~present)),
        collinear_frames=tuple(int(i) for i in np.flatnonzero(present & ~frame_ok)),
        gaps=gaps,
        outlier_frames=tuple(int(i) for i in np.flatnonzero(outliers.any(axis=1))),
    )
    return result, report
