"""From a hand trajectory to the robot: retarget, IK, DROID actions, in one call.

This is the open-loop "kinematic retargeting" result of the paper; the closed-loop
executor later re-derives its chunks from the robot's live state with
`robot.actions.chunk_from_state`.

A parallel gripper is symmetric under a half turn about its approach axis, so the
retargeted rotation R and R @ diag(-1, -1, 1) grasp alike. By default both are solved
for the whole trajectory and the one the arm tracks better is kept (it decides how
close joint 7 comes to its limits); the choice is reported as `gripper_flipped`, and
the stored TCP poses are the ones the robot tracks.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demodiffusion_core.atomic import save_npz_atomic
from demodiffusion_core.retarget.gripper import RetargetReport, retarget
from demodiffusion_core.robot.actions import to_droid_actions
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.types import ActionChunk, HandTrajectory, IKResult, RetargetedTrajectory, RetargetParams


@dataclass(frozen=True, eq=False)
class RobotDemo:
    """A demonstration retargeted to the Panda.

    Attributes:
        retargeted: TCP poses (T, 4, 4), openings, closed flags.
        ik: joints (T, 7), IK errors and reachable flags.
        actions: (T, 8) DROID actions (joint velocities clipped to the limits).
        report: degenerate frames and keypoint gaps.
        gripper_flipped: the poses were turned by a half turn about the approach axis.
    """

    retargeted: RetargetedTrajectory
    ik: IKResult
    actions: ActionChunk
    report: RetargetReport
    gripper_flipped: bool = False

    def summary(self) -> dict:
        """JSON-ready figures: frames, rate, closed fraction, degenerate and
        unreachable frame indices, IK errors (median, max over reachable frames)."""
        reach = self.ik.reachable
        pos = self.ik.position_error[reach] * 1e3
        rot = np.degrees(self.ik.rotation_error[reach])

        def stats(x: np.ndarray) -> dict:
            return {"median": float(np.median(x)), "max": float(np.max(x))} if len(x) else {"median": None, "max": None}

        return {
            "frames": self.retargeted.num_frames,
            "rate_hz": self.retargeted.rate_hz,
            "gripper_closed_fraction": float(self.retargeted.closed.mean()),
            "degenerate_frames": list(self.report.degenerate_frames),
            "unreachable_frames": [int(i) for i in np.flatnonzero(~reach)],
            "ik_position_error_mm": stats(pos),
            "ik_rotation_error_deg": stats(rot),
            "outlier_frames": list(self.report.outlier_frames),
            "keypoint_gaps": {"filled": len(self.report.gaps.filled), "unfilled": len(self.report.gaps.unfilled)},
            "gripper_flipped": self.gripper_flipped,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the result as an .npz (atomically): timestamps, tcp_poses, opening,
        closed, degenerate, q, ik_position_error, ik_rotation_error, reachable, actions."""
        r, ik = self.retargeted, self.ik
        return save_npz_atomic(
            path,
            timestamps=r.timestamps,
            rate_hz=np.float64(r.rate_hz),
            tcp_poses=r.tcp_poses,
            opening=r.opening,
            closed=r.closed,
            degenerate=r.degenerate,
            q=ik.joints.q,
            ik_position_error=ik.position_error,
            ik_rotation_error=ik.rotation_error,
            reachable=ik.reachable,
            actions=self.actions.actions,
        )


def flip_about_approach(poses: np.ndarray) -> np.ndarray:
    """(T, 4, 4) poses turned by pi about their own z axis (x and y negated)."""
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, :3, :2] *= -1.0
    return out


def _tracking_cost(ik: IKResult) -> tuple[int, float]:
    return int((~ik.reachable).sum()), float(ik.rotation_error.max() + 10.0 * ik.position_error.max())


def retarget_to_robot(
    hand: HandTrajectory,
    params: RetargetParams | None = None,
    solver: IKSolver | None = None,
    *,
    velocity_scale: float = 1.0,
    use_gripper_symmetry: bool = True,
) -> RobotDemo:
    """Retarget a hand trajectory, solve IK for every frame and form DROID actions.

    Args:
        hand: the demonstration.
        params: retargeting parameters (defaults: the paper's).
        solver: IK solver to reuse (it owns the robot model).
        velocity_scale: fraction of the joint velocity limits the actions may use.
        use_gripper_symmetry: also try the half-turned gripper and keep the better.
    """
    solver = solver or IKSolver()
    retargeted, report = retarget(hand, params)
    ik = solver.solve_trajectory(retargeted.tcp_poses, retargeted.timestamps, retargeted.rate_hz)
    flipped = False
    if use_gripper_symmetry:
        turned = flip_about_approach(retargeted.tcp_poses)
        ik_turned = solver.solve_trajectory(turned, retargeted.timestamps, retargeted.rate_hz)
        if _tracking_cost(ik_turned) < _tracking_cost(ik):
            retargeted, ik, flipped = dataclasses.replace(retargeted, tcp_poses=turned), ik_turned, True
    actions = to_droid_actions(ik.joints, retargeted.gripper_closing, solver.model.limits, velocity_scale=velocity_scale)
    return RobotDemo(retargeted, ik, actions, report, flipped)
