"""Preview a demo's refinement without running the simulator (what the s*/S slider shows).

The closed-loop executor (`rollout.execute`) re-plans every `open_loop` steps from the
robot's live state. The preview replaces the live state by the kinematic one: at each
re-plan frame t (0, open_loop, 2 open_loop, ...) the robot is put at the retargeted
IK joints q_t, the objects at their initial state in the demo's scene, and

1. the retargeted chunk is built from q_t toward the demo's next H poses
   (`robot.actions.chunk_from_state`, as the executor does);
2. ALL chunks are refined at noise level k in ONE batched policy call (`refine`);
3. each chunk's first `open_loop` actions are integrated open loop from q_t
   (velocities clipped to the limits, joints clipped into them) and FK gives the TCP
   positions.

Steps 1 and the observation features do not depend on k or the seed, so they are
computed once (`plan_preview`) and every slider move only runs step 2 and 3
(`preview`). k = 0 gives a refined path equal to the retargeted one exactly (the same
code runs on an identical chunk); k = 1 is the base policy.

Units: metres, seconds, rad/s; world = robot base frame.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from demodiffusion_core.checks import check_unit_interval
from demodiffusion_core.demo import RobotDemo
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.features import history, observation_vector
from demodiffusion_core.policy.policy import DiffusionPolicy
from demodiffusion_core.refine import refine
from demodiffusion_core.robot.actions import chunk_from_state, limit_velocities
from demodiffusion_core.robot.ik import IKSolver

GRIPPER = 7


@dataclass(frozen=True, eq=False)
class PreviewPlan:
    """The k-independent part of a preview.

    Attributes:
        frames: (R,) demo frame index of each re-plan.
        executed: (R,) actions of each chunk that are executed (<= open_loop).
        q_start: (R, 7) kinematic joints at each re-plan, radians.
        chunks: (R, H, 8) retargeted chunks (rad/s, gripper closing in [0, 1]).
        obs: (R, n_obs_steps, 28) policy observation features at each re-plan.
        prompt: the instruction the policy is conditioned on.
        timestamps: (T,) seconds of the demo frames.
        rate_hz: control rate.
        start_gripper: closing commanded at frame 0.
    """

    frames: np.ndarray
    executed: np.ndarray
    q_start: np.ndarray
    chunks: np.ndarray
    obs: np.ndarray
    prompt: str
    timestamps: np.ndarray
    rate_hz: float
    start_gripper: float

    @property
    def num_chunks(self) -> int:
        return len(self.frames)


@dataclass(frozen=True, eq=False)
class PreviewResult:
    """Retargeted and refined TCP paths at the demo's frames.

    Attributes:
        noise_level: k used.
        timestamps: (T,) seconds.
        retargeted_tcp, refined_tcp: (T, 3) TCP positions, metres.
        retargeted_gripper, refined_gripper: (T,) closing commands in [0, 1].
        refined_chunks: (R, H, 8) the refined chunks.
        seconds: wall time of the refinement and integration.
    """

    noise_level: float
    timestamps: np.ndarray
    retargeted_tcp: np.ndarray
    refined_tcp: np.ndarray
    retargeted_gripper: np.ndarray
    refined_gripper: np.ndarray
    refined_chunks: np.ndarray
    seconds: float


def plan_preview(
    demo: RobotDemo,
    object_state: np.ndarray,
    prompt: str,
    *,
    horizon: int = 10,
    n_obs_steps: int = 2,
    open_loop: int = 8,
    solver: IKSolver | None = None,
) -> PreviewPlan:
    """Build every re-plan's retargeted chunk and observation (k-independent).

    Args:
        demo: the retargeted demo (IK joints and TCP poses of T >= 2 frames).
        object_state: (11,) the scene's initial object state (`Task.object_state`).
        prompt: the task instruction.
        horizon: H, actions per chunk (the policy's).
        n_obs_steps: observation steps the policy is conditioned on.
        open_loop: actions executed per re-plan (the executor's).
        solver: IK solver to use (one per thread; it owns pinocchio data).
    """
    solver = solver or IKSolver()
    obj = np.asarray(object_state, dtype=np.float64)
    if obj.ndim != 1 or not np.all(np.isfinite(obj)):
        raise ValidationError(f"object_state: shape {obj.shape}, expected a finite (11,) vector")
    if not 1 <= open_loop <= horizon:
        raise ValidationError(f"open_loop: {open_loop}, expected 1..horizon ({horizon})")
    poses = demo.retargeted.tcp_poses
    closing = demo.retargeted.gripper_closing
    q = demo.ik.joints.q
    T = len(poses)
    if T < 2:
        raise ValidationError(f"demo: {T} frame(s), expected at least 2 to preview")
    frames = np.arange(0, T - 1, open_loop)
    executed = np.minimum(open_loop, T - 1 - frames)
    chunks = np.empty((len(frames), horizon, 8))
    for r, t in enumerate(frames):
        idx = np.minimum(np.arange(t + 1, t + 1 + horizon), T - 1)
        chunks[r] = chunk_from_state(solver, q[t], poses[idx], closing[idx]).actions
    tcp = solver.model.fk(q)
    feats = observation_vector(q, 1.0 - closing, tcp, np.broadcast_to(obj, (T, obj.shape[0])))
    obs = np.stack([history(feats, int(t), n_obs_steps) for t in frames])
    return PreviewPlan(frames, executed, q[frames].copy(), chunks, obs, prompt,
                       demo.retargeted.timestamps.copy(), float(demo.retargeted.rate_hz), float(closing[0]))


def _integrate_paths(plan: PreviewPlan, chunks: np.ndarray, solver: IKSolver) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) TCP positions and (T,) gripper commands of executing each chunk open loop."""
    model = solver.model
    limits = model.limits
    qs = [plan.q_start[0][None]]
    grip = [np.array([plan.start_gripper])]
    for r in range(plan.num_chunks):
        n = int(plan.executed[r])
        v = limit_velocities(chunks[r, :n, :7], limits)
        q = plan.q_start[r] + np.cumsum(v / plan.rate_hz, axis=0)
        qs.append(np.clip(q, limits.lower, limits.upper))
        grip.append(chunks[r, :n, GRIPPER])
    return model.fk(np.concatenate(qs))[:, :3, 3], np.concatenate(grip)


def preview(
    plan: PreviewPlan,
    policy: DiffusionPolicy | None,
    noise_level: float,
    seed: int = 0,
    *,
    solver: IKSolver | None = None,
) -> PreviewResult:
    """Refine every chunk of `plan` at noise level k in one batched call, and integrate.

    Args:
        plan: from `plan_preview`.
        policy: the pre-trained policy (may be None only for k = 0).
        noise_level: k = s*/S in [0, 1].
        seed: seed of the policy noise (same seed, same result).
        solver: IK solver whose model gives the FK (one per thread).
    """
    k = check_unit_interval("noise_level", noise_level)
    if k > 0 and policy is None:
        raise ValidationError(f"noise_level {k} needs a policy (only k = 0 previews without one)")
    solver = solver or IKSolver()
    start = time.perf_counter()
    generator = torch.Generator().manual_seed(int(seed))
    with torch.inference_mode():  # no autograd bookkeeping at all (about 5% faster than no_grad here)
        refined = plan.chunks.copy() if k == 0 else refine(policy, plan.obs, plan.prompt, plan.chunks, k, generator)
    retargeted_tcp, retargeted_grip = _integrate_paths(plan, plan.chunks, solver)
    refined_tcp, refined_grip = _integrate_paths(plan, refined, solver)
    return PreviewResult(k, plan.timestamps, retargeted_tcp, refined_tcp, retargeted_grip, refined_grip, refined,
                         time.perf_counter() - start)
