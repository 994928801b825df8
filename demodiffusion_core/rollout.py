"""The closed-loop executor shared by every method: kinematic, policy, demodiffusion.

At each re-plan, at demo frame t:
1. the retargeted chunk is built from the robot's *current* joints toward the demo's
   next H poses (`chunk_from_state`), so it stays consistent with where the robot is;
2. it is refined at noise level k, conditioned on the live observation (`refine`):
   k = 0 is kinematic retargeting, k = 1 the base policy, in between DemoDiffusion;
3. the first `open_loop` actions are executed, the gripper binarized as the paper
   does (closed when the command is at least 0.5).
The robot starts at the IK of the first retargeted pose (or at `start_q`, for
diagnostics); the episode lasts as long as the demo. Every re-plan is recorded for
replay and plots.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np
import torch

from demodiffusion_core.checks import check_count, check_unit_interval
from demodiffusion_core.demo import RobotDemo
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.features import observation_vector
from demodiffusion_core.policy.policy import DiffusionPolicy
from demodiffusion_core.refine import refine
from demodiffusion_core.robot.actions import chunk_from_state
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.interface import EnvObservation, RobotEnvironment

Method = Literal["kinematic", "policy", "demodiffusion"]
METHODS: tuple[str, ...] = ("kinematic", "policy", "demodiffusion")
GRIPPER = 7
#: The gripper is binarized as the paper does: closed (1) where the command >= this.
GRIPPER_CLOSE_AT = 0.5


@dataclass(frozen=True)
class ExecutorConfig:
    """How an episode is run.

    Attributes:
        method: "kinematic" (k = 0), "policy" (k = 1) or "demodiffusion" (0 < k < 1).
        noise_level: k = s*/S; forced to 0 / 1 for kinematic / policy.
        horizon: H, actions per chunk (the policy's horizon).
        open_loop: actions executed before re-planning (the paper's 8).
        binarize_gripper: send 1 if the gripper command >= 0.5, else 0.
        seed: seed of the policy's noise.
        draws: noise draws averaged per refined chunk (`refine`; 1 is the paper's method).
    """

    method: Method = "demodiffusion"
    noise_level: float = 0.2
    horizon: int = 10
    open_loop: int = 8
    binarize_gripper: bool = True
    seed: int = 0
    draws: int = 1

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValidationError(f"method: {self.method!r}, expected one of {', '.join(METHODS)}")
        k = check_unit_interval("noise_level", self.noise_level)
        k = {"kinematic": 0.0, "policy": 1.0}.get(self.method, k)
        if self.method == "demodiffusion" and not 0 < k < 1:
            raise ValidationError(f"noise_level: {k} for demodiffusion, expected 0 < k < 1 (0 is kinematic, 1 policy)")
        object.__setattr__(self, "noise_level", k)
        if not 1 <= self.open_loop <= self.horizon:
            raise ValidationError(f"open_loop: {self.open_loop}, expected 1..horizon ({self.horizon})")
        check_count("draws", self.draws)


@dataclass(frozen=True, eq=False)
class ReplanRecord:
    """One re-plan.

    Attributes:
        frame: demo frame index t at the re-plan.
        observation: the observation it was conditioned on.
        retargeted: (H, 8) chunk from the current state toward the demo.
        refined: (H, 8) the chunk after refinement (= retargeted for kinematic).
        executed: (n, 8) the actions sent (n <= open_loop).
        plan_seconds: wall time of chunk building + refinement.
    """

    frame: int
    observation: EnvObservation
    retargeted: np.ndarray
    refined: np.ndarray
    executed: np.ndarray
    plan_seconds: float


@dataclass(frozen=True, eq=False)
class Episode:
    """A finished rollout: its config, every re-plan, the TCP path and the outcome."""

    config: ExecutorConfig
    replans: tuple[ReplanRecord, ...]
    tcp_path: np.ndarray
    success: bool
    seconds: float

    @property
    def steps(self) -> int:
        return sum(len(r.executed) for r in self.replans)


def features(obs: EnvObservation) -> np.ndarray:
    """(28,) policy features of an observation."""
    r = obs.robot
    return observation_vector(r.q, r.gripper_opening, r.tcp_pose, obs.object_state)


def execute(
    env: RobotEnvironment,
    demo: RobotDemo,
    config: ExecutorConfig,
    policy: DiffusionPolicy | None = None,
    solver: IKSolver | None = None,
    on_step: Callable[[EnvObservation], None] | None = None,
    on_replan: Callable[[ReplanRecord], None] | None = None,
    start_q: np.ndarray | None = None,
) -> Episode:
    """Run one closed-loop episode of `config.method` on `env`, following `demo`.

    `on_step(obs)` is called after the reset and after every control step (to render,
    log or read extra state while the episode runs); `on_replan(record)` right after
    each re-plan, before its actions run. An exception raised by either (a cancelled
    job) propagates at once: no further step is taken. `start_q` (7,) radians: start the
    arm there instead of at the IK of the demo's first pose (`bench.start_states`)."""
    if config.noise_level > 0 and policy is None:
        raise ValidationError(f"method {config.method} needs a policy")
    if policy is not None and policy.config.horizon != config.horizon:
        raise ValidationError(f"horizon: {config.horizon}, but the policy predicts {policy.config.horizon}")
    solver = solver or IKSolver()
    start = time.perf_counter()
    poses = demo.retargeted.tcp_poses
    closing = demo.retargeted.gripper_closing
    T = len(poses)
    generator = torch.Generator().manual_seed(config.seed)
    obs = env.reset(demo.ik.joints.q[0] if start_q is None else start_q)
    if on_step is not None:
        on_step(obs)
    n_obs = policy.config.n_obs_steps if policy is not None else 1
    history: deque[np.ndarray] = deque([features(obs)] * n_obs, maxlen=n_obs)
    replans: list[ReplanRecord] = []
    path = [obs.robot.tcp_pose[:3, 3].copy()]
    t = 0
    while t < T - 1:
        plan_start = time.perf_counter()
        idx = np.minimum(np.arange(t + 1, t + 1 + config.horizon), T - 1)
        retargeted = chunk_from_state(solver, obs.robot.q, poses[idx], closing[idx]).actions
        if config.noise_level == 0:
            refined = retargeted
        else:
            refined = refine(policy, np.stack(history), obs.prompt, retargeted, config.noise_level, generator,
                             draws=config.draws)
        plan_seconds = time.perf_counter() - plan_start
        n = min(config.open_loop, T - 1 - t)
        executed = refined[:n].copy()
        if config.binarize_gripper:
            executed[:, GRIPPER] = (executed[:, GRIPPER] >= GRIPPER_CLOSE_AT).astype(np.float64)
        record = ReplanRecord(t, obs, retargeted, refined, executed, plan_seconds)
        if on_replan is not None:
            on_replan(record)
        for action in executed:
            obs = env.step(action)
            if on_step is not None:
                on_step(obs)
            history.append(features(obs))
            path.append(obs.robot.tcp_pose[:3, 3].copy())
        replans.append(record)
        t += n
    return Episode(config, tuple(replans), np.asarray(path), bool(env.success()), time.perf_counter() - start)
