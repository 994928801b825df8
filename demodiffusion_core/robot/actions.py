"""Robot actions in the DROID layout: 7 joint velocities (rad/s) + gripper closing.

- `to_droid_actions` turns a joint trajectory and gripper commands into one action
  per frame (the whole open-loop retargeted trajectory).
- `chunk_from_state` builds the retargeted action chunk that the closed-loop executor
  refines: from the robot's *current* joints, velocity-limited IK steps toward the
  demo's next H poses, so the chunk is consistent with where the robot really is.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.model import JointLimits
from demodiffusion_core.types import ActionChunk, JointTrajectory

DROID_RATE_HZ = 15.0


def limit_velocities(velocities: np.ndarray, limits: JointLimits, scale: float = 1.0) -> np.ndarray:
    """Clip (..., 7) joint velocities (rad/s) to `scale` times the URDF limits."""
    vmax = limits.velocity * scale
    return np.clip(velocities, -vmax, vmax)


def to_droid_actions(
    joints: JointTrajectory,
    gripper_closing: np.ndarray,
    limits: JointLimits,
    *,
    velocity_scale: float = 1.0,
) -> ActionChunk:
    """One DROID action per frame from a joint trajectory.

    Action t moves the arm from q_t toward q_{t+1}: v_t = (q_{t+1} - q_t) * rate,
    clipped to the velocity limits; the last action holds still.

    Args:
        joints: (T, 7) joint positions at `joints.rate_hz`.
        gripper_closing: (T,) in [0, 1], 1 = closed.
        limits: joint limits (velocity limits are used).
        velocity_scale: fraction of the URDF velocity limits allowed.

    Returns:
        ActionChunk of T actions, shape (T, 8).
    """
    g = np.asarray(gripper_closing, dtype=np.float64)
    if g.shape != (joints.num_frames,):
        raise ValidationError(f"gripper_closing: shape {g.shape}, expected ({joints.num_frames},)")
    v = np.zeros_like(joints.q)
    v[:-1] = np.diff(joints.q, axis=0) * joints.rate_hz
    v = limit_velocities(v, limits, velocity_scale)
    return ActionChunk(np.concatenate([v, g[:, None]], axis=1), joints.rate_hz)


def chunk_from_state(
    solver: IKSolver,
    q_now: np.ndarray,
    tcp_poses: np.ndarray,
    gripper_closing: np.ndarray,
    *,
    rate_hz: float = DROID_RATE_HZ,
    velocity_scale: float = 1.0,
    iterations: int = 10,
) -> ActionChunk:
    """The retargeted action chunk from the robot's current joints.

    For each target pose in turn: IK warm-started from the previous (simulated)
    configuration, then a joint step clipped to what the velocity limits allow in one
    control period. The chunk is what a perfect position-tracking robot would need to
    follow the demo from where it is now.

    Args:
        solver: IK solver (owns the robot model and limits).
        q_now: (7,) current arm joints, radians.
        tcp_poses: (H, 4, 4) the demo's next H TCP poses, poses[t+1 : t+H+1].
        gripper_closing: (H,) gripper commands for the same frames, in [0, 1].
        rate_hz: control rate; each action lasts 1 / rate_hz seconds.
        velocity_scale: fraction of the URDF velocity limits allowed.
        iterations: IK iterations per pose (warm starts converge in a few).

    Returns:
        ActionChunk of shape (H, 8).
    """
    poses = np.asarray(tcp_poses, dtype=np.float64)
    q = np.asarray(q_now, dtype=np.float64)
    g = np.asarray(gripper_closing, dtype=np.float64)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValidationError(f"q_now: shape {q.shape} (finite: {bool(np.all(np.isfinite(q)))}), expected 7 finite joints")
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise ValidationError(f"tcp_poses: shape {poses.shape}, expected (H, 4, 4) with H >= 1")
    if g.shape != (len(poses),):
        raise ValidationError(f"gripper_closing: shape {g.shape}, expected ({len(poses)},)")
    max_step = solver.model.limits.velocity * velocity_scale / rate_hz
    velocities = np.empty((len(poses), 7))
    for h, target in enumerate(poses):
        q_goal, _ = solver.solve(target, q, iterations)
        step = np.clip(q_goal - q, -max_step, max_step)
        velocities[h] = step * rate_hz
        q = q + step
    return ActionChunk(np.concatenate([velocities, g[:, None]], axis=1), rate_hz)


def integrate(q_start: np.ndarray, chunk: ActionChunk) -> np.ndarray:
    """Joint positions reached by executing a chunk exactly: (H + 1, 7), q_start first."""
    steps = chunk.joint_velocities / chunk.rate_hz
    return np.concatenate([np.asarray(q_start)[None], np.asarray(q_start) + np.cumsum(steps, axis=0)])
