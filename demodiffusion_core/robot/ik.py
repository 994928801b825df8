"""Inverse kinematics of TCP poses for the Panda (damped least squares on pinocchio).

Each pose is solved by Levenberg-Marquardt steps on the SE(3) log error, using the
exact Jacobian of the log map (`pin.Jlog6`), with every iterate clipped into the joint
limits. A trajectory is solved frame by frame, warm-started from the previous
solution, so consecutive configurations stay on one IK branch. The first frame is
seeded from a ready posture, then from seeded random restarts if that fails.

Why not pin-pink: its QP per step costs about a millisecond, so the 282-frame real
demo would take seconds; plain DLS on pinocchio does it in well under 0.2 s and gives
the same answers inside the limits.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from demodiffusion_core.robot.model import HOME_Q, PandaModel
from demodiffusion_core.types import IKResult, JointTrajectory


@dataclass(frozen=True)
class IKParams:
    """Solver settings.

    Attributes:
        damping: Levenberg-Marquardt damping lambda (added as lambda * I to J J^T).
        max_iterations: iterations per warm-started frame.
        first_frame_iterations: iterations per attempt on the first frame.
        restarts: random restarts tried on the first frame after the ready posture.
        max_step: largest joint change per iteration, radians.
        tolerance: stop when the log error (metres / radians) is below this.
        reachable_position: a frame is reachable if its position error is below this (m).
        reachable_rotation: ... and its rotation error below this (rad).
        limit_margin: iterates stay this far inside the joint limits (rad).
        seed: seed of the random restarts.
    """

    damping: float = 1e-6
    max_iterations: int = 50
    first_frame_iterations: int = 200
    restarts: int = 20
    max_step: float = 0.3
    tolerance: float = 1e-5
    reachable_position: float = 5e-3
    reachable_rotation: float = np.radians(2.0)
    limit_margin: float = 1e-4
    seed: int = 0


def pose_errors(model: PandaModel, q: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and rotation (rad) errors between FK(q) and target poses.

    Args:
        q: (T, 7) joints; targets: (T, 4, 4) poses.

    Returns:
        (T,) position errors and (T,) rotation angles of R_fk^T R_target.
    """
    fk = model.fk(q)
    pos = np.linalg.norm(fk[:, :3, 3] - targets[:, :3, 3], axis=-1)
    rel = np.einsum("nji,njk->nik", fk[:, :3, :3], targets[:, :3, :3])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return pos, np.arccos(cos)


class IKSolver:
    """Damped-least-squares IK for the Panda TCP frame (`panda_hand_tcp`)."""

    def __init__(self, model: PandaModel | None = None, params: IKParams | None = None) -> None:
        self.model = model or PandaModel()
        self.params = params or IKParams()
        limits = self.model.limits
        self._lower = limits.lower + self.params.limit_margin
        self._upper = limits.upper - self.params.limit_margin

    def solve(self, target: np.ndarray, q_init: np.ndarray, iterations: int | None = None) -> tuple[np.ndarray, float]:
        """Refine joints toward one TCP pose.

        Args:
            target: (4, 4) TCP pose in the robot base frame.
            q_init: (7,) starting joints, radians.
            iterations: iteration budget (default `params.max_iterations`).

        Returns:
            (7,) joints within the limits, and the final log-error norm.
        """
        p = self.params
        m = self.model
        desired = pin.SE3(np.asarray(target, dtype=np.float64))
        q = np.clip(np.asarray(q_init, dtype=np.float64), self._lower, self._upper)
        eye6 = np.eye(6)
        err_norm = np.inf
        for _ in range(iterations or p.max_iterations):
            current, J = m.tcp_placement_and_jacobian(q)
            delta = current.actInv(desired)
            err = pin.log6(delta).vector
            err_norm = float(np.linalg.norm(err))
            if err_norm < p.tolerance:
                break
            Jl = pin.Jlog6(delta.inverse()) @ J
            dq = Jl.T @ np.linalg.solve(Jl @ Jl.T + p.damping * eye6, err)
            step = np.abs(dq).max()
            if step > p.max_step:
                dq *= p.max_step / step
            q = np.clip(q + dq, self._lower, self._upper)
        return q, err_norm

    def solve_first(self, target: np.ndarray, q_seed: np.ndarray | None = None) -> np.ndarray:
        """Solve a pose from scratch: the seed (or ready posture), then random restarts.

        Returns the best joints found (lowest log error), reachable or not.
        """
        p = self.params
        rng = np.random.default_rng(p.seed)
        seed = HOME_Q if q_seed is None else np.asarray(q_seed, dtype=np.float64)
        best_q, best_err = self.solve(target, seed, p.first_frame_iterations)
        for _ in range(p.restarts):
            if best_err < p.tolerance * 10:
                break
            q, err = self.solve(target, rng.uniform(self._lower, self._upper), p.first_frame_iterations)
            if err < best_err:
                best_q, best_err = q, err
        return best_q

    def solve_trajectory(
        self,
        tcp_poses: np.ndarray,
        timestamps: np.ndarray,
        rate_hz: float,
        q_init: np.ndarray | None = None,
    ) -> IKResult:
        """IK of a pose trajectory, warm-started frame to frame.

        Args:
            tcp_poses: (T, 4, 4) targets.
            timestamps: (T,) seconds.
            rate_hz: nominal rate.
            q_init: (7,) seed of the first frame (default: the ready posture plus
                restarts). The robot starts at the IK of the first pose.

        Returns:
            Joint trajectory, per-frame errors and reachable flags.
        """
        poses = np.asarray(tcp_poses, dtype=np.float64)
        q = np.empty((len(poses), 7))
        q[0] = self.solve_first(poses[0], q_init)
        for t in range(1, len(poses)):
            q[t], _ = self.solve(poses[t], q[t - 1])
        pos_err, rot_err = pose_errors(self.model, q, poses)
        reachable = (pos_err <= self.params.reachable_position) & (rot_err <= self.params.reachable_rotation)
        return IKResult(JointTrajectory(q, timestamps, rate_hz), pos_err, rot_err, reachable)
