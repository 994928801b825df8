"""Executing keyframe plans: minimum-jerk interpolation and tracking with IK.

`densify` turns keyframes into one TCP pose per control step with a minimum-jerk time
law (positions) and slerp (rotations) under the same law, the smooth bell-shaped speed
profile of human reaching. `run_plan` tracks those poses on a `TaskEnv` with the
retargeting chain's `chunk_from_state` (one velocity-limited IK step per control
period), so scripted experts and retargeted demos reach the robot the same way.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from demodiffusion_core.robot.actions import chunk_from_state
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.sim.task import Keyframe, Observation, TaskEnv


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk time law on [0, 1]: 10 s^3 - 15 s^4 + 6 s^5."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def densify(
    start_pose: np.ndarray, start_gripper: float, keyframes: Sequence[Keyframe], rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """One pose and gripper command per control step along the keyframes.

    Args:
        start_pose: (4, 4) current TCP pose.
        start_gripper: current closing in [0, 1].
        keyframes: the plan.
        rate_hz: control rate.

    Returns:
        poses (N, 4, 4) and gripper closings (N,), where N is the plan's duration in
        control steps; the gripper switches to each keyframe's value at the start of
        the segment that leads to it.
    """
    poses, grips = [], []
    prev_pose = np.asarray(start_pose, dtype=np.float64)
    for kf in keyframes:
        n = max(1, int(round(kf.duration * rate_hz)))
        s = min_jerk(np.arange(1, n + 1) / n)
        rots = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([prev_pose[:3, :3], kf.tcp_pose[:3, :3]])))(s)
        seg = np.tile(np.eye(4), (n, 1, 1))
        seg[:, :3, :3] = rots.as_matrix()
        seg[:, :3, 3] = prev_pose[:3, 3] + s[:, None] * (kf.tcp_pose[:3, 3] - prev_pose[:3, 3])
        poses.append(seg)
        grips.append(np.full(n, kf.gripper))
        prev_pose = kf.tcp_pose
    if not poses:
        return np.zeros((0, 4, 4)), np.zeros(0)
    del start_gripper  # the gripper command is a step signal: only the targets matter
    return np.concatenate(poses), np.concatenate(grips)


@dataclass(frozen=True, eq=False)
class EpisodeRecord:
    """A finished episode.

    Attributes:
        observations: one per control step, before each action.
        actions: (N, 8) the DROID actions sent.
        success: the task's success check at the end.
    """

    observations: tuple[Observation, ...]
    actions: np.ndarray
    success: bool


def run_plan(
    env: TaskEnv,
    keyframes: Sequence[Keyframe],
    solver: IKSolver,
    *,
    action_noise: Callable[[int], np.ndarray] | None = None,
    settle_steps: int = 8,
) -> EpisodeRecord:
    """Track a plan from the env's current state; return the recorded episode.

    Args:
        env: a reset environment.
        keyframes: the plan.
        solver: IK solver (reuse one per process).
        action_noise: optional `f(step) -> (7,)` joint-velocity noise, rad/s, added to
            the executed action (recovery data); the recorded action is the clean one.
        settle_steps: extra steps holding the last pose before the success check.
    """
    rate = env.robot.config.control_hz
    obs = env.observe()
    poses, grips = densify(obs.robot.tcp_pose, 1.0 - obs.robot.gripper_opening, keyframes, rate)
    if len(poses):
        poses = np.concatenate([poses, np.repeat(poses[-1:], settle_steps, axis=0)])
        grips = np.concatenate([grips, np.repeat(grips[-1:], settle_steps)])
    observations, actions = [], []
    for t in range(len(poses)):
        chunk = chunk_from_state(solver, obs.robot.q, poses[t : t + 1], grips[t : t + 1], rate_hz=rate)
        action = chunk.actions[0]
        executed = action.copy()
        if action_noise is not None:
            executed[:7] += action_noise(t)
        observations.append(obs)
        actions.append(action)
        obs = env.step(executed)
    return EpisodeRecord(tuple(observations), np.asarray(actions).reshape(-1, 8), env.success())
