"""The teleoperation controller: operator TCP targets in, one DROID action per tick out.

Each control tick (15 Hz) turns the operator's latest input, a TCP target pose and a
gripper command, into one action for a `RobotEnvironment`:

1. **Clutch**: the robot moves only while the clutch is held (an input with
   `clutch=True`). Released, it holds still: zero joint velocities, the gripper as it
   was commanded last.
2. **Dead-man stop**: an input older than `deadman_s` (0.5 s) counts as none: zero
   velocity, and the session must pass the start check again before it moves.
3. **Start check** (on every engagement): the IK of the target, warm-started from the
   robot's joints, must be reachable and within `start_max_joint_delta` rad of the
   robot on every joint, else the controller refuses to engage and says why (and
   checks again 3 times a second while the operator brings the target back). We use
   GELLO's numbers as the reference: GELLO refuses to start when the leader arm is
   more than 0.8 rad from the follower on any joint, then moves at most 0.05 rad per
   step toward it. GELLO steps at its control rate (100 Hz by default: 5 rad/s);
   here a step is one 15 Hz period, so the ramp is 0.75 rad/s.
4. **Ramp**: after a passed check the arm moves toward the target's IK at most
   `ramp_step` rad per joint per tick, until it is within one ramp step.
5. **Engaged**: IK warm-started from the previous solution, then a joint step clipped
   to `velocity_scale` times the URDF velocity limits per period. A target that jumps
   more than `start_max_joint_delta` away while engaged is refused (re-engage).
   A parallel gripper grasps alike when turned a half turn about its approach axis
   (`demo.flip_about_approach`), so at each engagement both the target and its
   half-turned twin are solved and the one nearer the robot's joints is followed
   for the whole engagement (`gripper_turned`); a live hand's retargeted frame is
   then never refused for pointing the fingers the other way round. Off with
   `use_gripper_symmetry=False`.
   With DemoDiffusion assist (`noise_level` k > 0) the retargeted chunk toward the
   target (H actions) is refined at k by the policy, conditioned on the live
   observation (`refine.refine`), in a worker beside the loop (`teleop.assist`): the
   tick waits for it until the period's `deadline` and otherwise sends the next
   action of the newest refined chunk (the policy's plan for this tick), so a
   refinement that takes most of a period does not lower the control rate. Without
   a deadline (`step_once`) it waits, and the refined chunk's first action is sent.

The gripper command is binarized as in rollouts (closed when >= 0.5). Every action
still goes through the robot's own safety layer; this controller never bypasses it.
Thread-safety: `push`, `release` and `estop` may be called from any thread while one
thread calls `tick`.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from demodiffusion_core.checks import check_positive, check_unit_interval
from demodiffusion_core.demo import flip_about_approach
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.policy import DiffusionPolicy
from demodiffusion_core.refine import refine
from demodiffusion_core.robot.ik import IKSolver, pose_errors
from demodiffusion_core.robot.interface import EnvObservation
from demodiffusion_core.rollout import GRIPPER_CLOSE_AT, features
from demodiffusion_core.teleop.assist import AssistPlanner, RefinedChunk
from demodiffusion_core.teleop.pose import check_target_pose

TeleopState = Literal["idle", "refused", "ramping", "engaged", "deadman", "estopped", "stopped"]
#: States in which the arm is commanded to move.
MOVING_STATES: tuple[str, ...] = ("ramping", "engaged")
#: GELLO's start check and ramp (gello_software, run_env.py): the reference we compare with.
GELLO_START_MAX_JOINT_DELTA = 0.8
GELLO_RAMP_STEP = 0.05
#: IK iterations of the start check (from the robot's joints, not a previous solution).
START_IK_ITERATIONS = 100
#: While refused, the start check runs again every this many ticks (3 times a second).
RECHECK_TICKS = 5


@dataclass(frozen=True)
class TeleopConfig:
    """How operator targets become actions.

    Attributes:
        rate_hz: control rate (DROID: 15 Hz); one action per tick.
        deadman_s: an input older than this brings zero velocity (seconds).
        start_max_joint_delta: the start check: largest joint distance (rad) between
            the robot and the target's IK at which the controller engages.
        ramp_step: largest joint change per tick while ramping toward the target (rad).
        velocity_scale: fraction of the URDF velocity limits used while engaged.
        ik_iterations: IK iterations per tick (warm-started).
        reach_position: the target is reachable if the IK's position error is below
            this (m) ...
        reach_rotation: ... and its rotation error below this (rad).
        horizon: H, actions in the retargeted chunk that assist refines.
        noise_level: DemoDiffusion assist k = s*/S; 0 sends the retargeted action.
        seed: seed of the assist's noise.
        use_gripper_symmetry: at each engagement also try the target turned a half
            turn about the gripper's approach axis, and follow the nearer of the two.
    """

    rate_hz: float = 15.0
    deadman_s: float = 0.5
    start_max_joint_delta: float = GELLO_START_MAX_JOINT_DELTA
    ramp_step: float = GELLO_RAMP_STEP
    velocity_scale: float = 0.5
    ik_iterations: int = 20
    reach_position: float = 0.01
    reach_rotation: float = float(np.radians(5.0))
    horizon: int = 10
    noise_level: float = 0.0
    seed: int = 0
    use_gripper_symmetry: bool = True

    def __post_init__(self) -> None:
        for name in ("rate_hz", "deadman_s", "start_max_joint_delta", "ramp_step", "reach_position", "reach_rotation"):
            check_positive(name, getattr(self, name))
        check_unit_interval("velocity_scale", self.velocity_scale, open_low=True)
        check_unit_interval("noise_level", self.noise_level)
        if self.ik_iterations < 1 or self.horizon < 1:
            raise ValidationError(f"ik_iterations {self.ik_iterations} / horizon {self.horizon}: expected >= 1")


@dataclass(frozen=True, eq=False)
class OperatorInput:
    """One operator command.

    Attributes:
        tcp_pose: (4, 4) target TCP pose in the robot base frame (checked).
        gripper: gripper closing in [0, 1] (1 = closed), as in DROID actions.
        time: when it was captured (a camera frame) or received (a gizmo / REST
            target), seconds on the controller's clock.
        clutch: the operator holds the clutch.
    """

    tcp_pose: np.ndarray
    gripper: float
    time: float
    clutch: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "tcp_pose", check_target_pose(self.tcp_pose))
        object.__setattr__(self, "gripper", check_unit_interval("gripper", self.gripper))
        if not np.isfinite(self.time):
            raise ValidationError(f"time: {self.time}, expected finite seconds")


@dataclass(frozen=True, eq=False)
class TeleopCommand:
    """What one tick decided.

    Attributes:
        action: (8,) the DROID action to send.
        state: the controller's state after the tick.
        message: why (shown to the operator).
        input_time: capture time of the input this action follows (None: no input).
        q_goal: (7,) IK of the target, when one was solved.
        retargeted: (H - assist_offset, 8) the chunk toward the target from this tick
            on (engaged, assist on), else (1, 8); `action` is its first row refined.
        refined: the chunk after refinement, the same rows (= retargeted without assist).
        plan_seconds: wall time of the tick: IK + chunk (+ waiting for the assist).
        assist_wait_seconds: of which waiting for the assist's refinement.
        assist_chunk: assist: the refined chunk the action comes from ...
        assist_offset: ... and which of its actions was sent (ticks since it was planned).
        gripper_turned: the target is followed turned a half turn about the approach
            axis (the equivalent grasp nearer the arm, chosen at engagement).
    """

    action: np.ndarray
    state: TeleopState
    message: str
    input_time: float | None
    q_goal: np.ndarray | None
    retargeted: np.ndarray
    refined: np.ndarray
    plan_seconds: float
    assist_wait_seconds: float = 0.0
    assist_chunk: RefinedChunk | None = None
    assist_offset: int | None = None
    gripper_turned: bool = False


def chunk_toward(q_now: np.ndarray, q_goal: np.ndarray, gripper: float, horizon: int, max_step: np.ndarray,
                 rate_hz: float) -> np.ndarray:
    """(H, 8) actions that move from q_now toward q_goal by at most `max_step` (7,) rad
    per period, then hold; gripper column constant."""
    out = np.zeros((horizon, 8))
    q = np.asarray(q_now, dtype=np.float64).copy()
    for h in range(horizon):
        step = np.clip(q_goal - q, -max_step, max_step)
        out[h, :7] = step * rate_hz
        q = q + step
    out[:, 7] = gripper
    return out


class TeleopController:
    """See the module docstring.

    Args:
        config: limits, rates, assist level.
        solver: IK solver (its model gives the velocity limits); one per controller.
        policy: the policy for assist (needed when `config.noise_level` > 0).
        prompt: the task instruction the policy is conditioned on.
    """

    def __init__(self, config: TeleopConfig | None = None, solver: IKSolver | None = None,
                 policy: DiffusionPolicy | None = None, prompt: str = "") -> None:
        self.config = config or TeleopConfig()
        if self.config.noise_level > 0:
            if policy is None:
                raise ValidationError(f"noise_level {self.config.noise_level}: assist needs a policy")
            if policy.config.horizon != self.config.horizon:
                raise ValidationError(f"horizon: {self.config.horizon}, but the policy predicts {policy.config.horizon}")
        self.solver = solver or IKSolver()
        self.policy = policy
        self.prompt = prompt
        self._lock = threading.Lock()
        self._latest: OperatorInput | None = None
        self._estop = False
        self._stopped = False
        self._state: TeleopState = "idle"
        self._message = "waiting for the operator: hold the clutch to move"
        self._q_goal: np.ndarray | None = None
        self._turned = False  # the engagement follows the half-turned target
        self._refused_ticks = 0
        self._gripper: float | None = None
        self._history: deque[np.ndarray] = deque(maxlen=policy.config.n_obs_steps if policy is not None else 1)
        self._planner = (AssistPlanner(policy, prompt, self.config.noise_level,
                                       torch.Generator().manual_seed(self.config.seed))
                         if self.config.noise_level > 0 else None)
        self._ticks = 0
        vmax = self.solver.model.limits.velocity * self.config.velocity_scale
        self._max_step = vmax / self.config.rate_hz

    # ------------------------------------------------------------- inputs

    def push(self, inp: OperatorInput) -> None:
        """The operator's newest command (replaces any older one)."""
        with self._lock:
            self._latest = inp

    def release(self) -> None:
        """The operator let go of the clutch."""
        with self._lock:
            if self._latest is not None:
                self._latest = OperatorInput(self._latest.tcp_pose, self._latest.gripper, self._latest.time, False)

    def estop(self) -> None:
        """Emergency stop: zero velocity from the next tick on, for good."""
        with self._lock:
            self._estop = True

    def stop(self) -> None:
        """End the session: zero velocity from the next tick on."""
        with self._lock:
            self._stopped = True

    @property
    def state(self) -> TeleopState:
        """The current state (an e-stop or a stop shows at once, before the next tick)."""
        with self._lock:
            if self._estop:
                return "estopped"
            if self._stopped:
                return "stopped"
        return self._state

    @property
    def message(self) -> str:
        with self._lock:
            if self._estop:
                return "emergency stop: the session is over, motion stopped"
            if self._stopped:
                return "session stopped"
        return self._message

    def warm_up(self, obs: EnvObservation) -> float:
        """Run the assist's refinement once on a still chunk (the policy's first call
        pays for lazy set-up: seconds, which must not stall a running loop); returns
        the seconds it took (0 without assist)."""
        if self.config.noise_level == 0:
            return 0.0
        start = time.perf_counter()
        still = np.zeros((self.config.horizon, 8))
        refine(self.policy, np.stack([features(obs)] * self._history.maxlen), self.prompt, still,
               self.config.noise_level, torch.Generator().manual_seed(self.config.seed))
        return time.perf_counter() - start

    def close(self) -> None:
        """End the assist's worker thread (the session is over)."""
        if self._planner is not None:
            self._planner.close()

    # ------------------------------------------------------------- the tick

    def tick(self, obs: EnvObservation, now: float, deadline: float | None = None) -> TeleopCommand:
        """The action for this control period, given the robot's observation `obs`;
        `deadline` (clock time): how long the assist may wait for a refinement."""
        start = time.perf_counter()
        self._ticks += 1
        q = np.asarray(obs.robot.q, dtype=np.float64)
        if self._gripper is None:
            self._gripper = float(obs.robot.gripper_opening < 0.5)
        self._history.append(features(obs))
        with self._lock:
            inp, estop, stopped = self._latest, self._estop, self._stopped
        if estop:
            return self._hold(start, "estopped", "emergency stop: the session is over, motion stopped")
        if stopped:
            return self._hold(start, "stopped", "session stopped")
        if inp is None:
            return self._hold(start, "idle", "waiting for the operator: hold the clutch to move")
        if not inp.clutch:
            return self._hold(start, "idle", "clutch released: holding still", inp)
        age = now - inp.time
        if age > self.config.deadman_s:
            return self._hold(start, "deadman", f"no operator input for {age:.2f} s (dead-man stop after "
                              f"{self.config.deadman_s:g} s): zero velocity; move the target to resume", inp)
        gripper = float(inp.gripper >= GRIPPER_CLOSE_AT)
        moving = self._state in MOVING_STATES
        if not moving and self._state == "refused":
            # A refused target is checked again every RECHECK_TICKS ticks only: the check
            # solves the IK from the robot's joints (START_IK_ITERATIONS), costly each tick.
            self._refused_ticks += 1
            if self._refused_ticks % RECHECK_TICKS:
                return self._hold(start, "refused", self._message, inp)
        if moving and self._q_goal is not None:
            target = flip_about_approach(inp.tcp_pose[None])[0] if self._turned else inp.tcp_pose
            q_goal, reason = self._solve(target, self._q_goal, self.config.ik_iterations)
        else:
            q_goal, reason, self._turned = self._solve_nearer(inp.tcp_pose, q)
        if reason:
            return self._hold(start, "refused", reason, inp)
        delta = np.abs(q_goal - q)
        worst = int(np.argmax(delta))
        if delta[worst] > self.config.start_max_joint_delta:
            distance = float(np.linalg.norm(inp.tcp_pose[:3, 3] - obs.robot.tcp_pose[:3, 3]))
            return self._hold(start, "refused", (
                f"start check: the target needs joint {worst + 1} to move {delta[worst]:.2f} rad (TCP {distance * 100:.1f} cm "
                f"away); at most {self.config.start_max_joint_delta:g} rad is engaged (GELLO's 0.8 rad rule): "
                "bring the target back to the robot's TCP"), inp)
        self._q_goal = q_goal
        self._gripper = gripper
        if not moving or self._state == "ramping":
            step = np.clip(q_goal - q, -self.config.ramp_step, self.config.ramp_step)
            done = delta[worst] <= self.config.ramp_step
            self._set("engaged" if done else "ramping",
                      "following the target" if done else f"ramping toward the target ({delta[worst]:.2f} rad left)")
            action = np.concatenate([step * self.config.rate_hz, [gripper]])
            chunk = action[None]
            return TeleopCommand(action, self._state, self._message, inp.time, q_goal, chunk, chunk,
                                 time.perf_counter() - start, gripper_turned=self._turned)
        k = self.config.noise_level
        horizon = self.config.horizon if k > 0 else 1
        retargeted = chunk_toward(q, q_goal, gripper, horizon, self._max_step, self.config.rate_hz)
        if k > 0:
            remaining = None if deadline is None else deadline - now - (time.perf_counter() - start)
            chunk, waited = self._assisted(retargeted, inp.time, remaining)
            offset = self._ticks - chunk.tick
            retargeted, refined, input_time = chunk.retargeted[offset:], chunk.refined[offset:], chunk.input_time
            action = refined[0].copy()
        else:
            chunk, waited, offset = None, 0.0, None
            action, refined, input_time = retargeted[0].copy(), retargeted, inp.time
        vmax = self._max_step * self.config.rate_hz
        action[:7] = np.clip(action[:7], -vmax, vmax)
        action[7] = float(action[7] >= GRIPPER_CLOSE_AT)
        self._set("engaged", "following the target" + (f" (DemoDiffusion assist, k = {k:g})" if k > 0 else "")
                  + (" with the gripper turned a half turn (the same grasp, nearer the arm)" if self._turned else ""))
        return TeleopCommand(action, self._state, self._message, input_time, q_goal, retargeted, refined,
                             time.perf_counter() - start, waited, chunk, offset, self._turned)

    # ------------------------------------------------------------- helpers

    def _assisted(self, retargeted: np.ndarray, input_time: float,
                  remaining: float | None) -> tuple[RefinedChunk, float]:
        """The refined chunk this tick's action comes from, and the seconds waited for it
        (at most `remaining` seconds, the time to the tick's deadline, when a refined chunk
        covers this tick; None: no deadline)."""
        start = time.perf_counter()
        planner, tick, history = self._planner, self._ticks, np.stack(self._history)
        submitted = planner.submit(tick, history, retargeted, input_time)  # skipped while one is in work
        chunk = planner.usable(tick)
        if chunk is None or remaining is None:
            # no deadline, or no refined chunk covers this tick yet (an engagement's first
            # tick): wait for this tick's own chunk
            while not submitted:  # the worker was finishing an older tick's chunk
                planner.wait()
                submitted = planner.submit(tick, history, retargeted, input_time)
            planner.wait()
            chunk = planner.usable(tick)
        elif chunk.tick != tick:  # this tick's chunk may still make the deadline
            planner.wait(max(0.0, remaining))
            chunk = planner.usable(tick) or chunk
        return chunk, time.perf_counter() - start

    def _set(self, state: TeleopState, message: str) -> None:
        self._state, self._message = state, message

    def _hold(self, start: float, state: TeleopState, message: str, inp: OperatorInput | None = None) -> TeleopCommand:
        self._set(state, message)
        self._q_goal = None  # every new engagement passes the start check again
        if self._planner is not None:
            self._planner.reset()  # and never sends a chunk refined before it
        if state != "refused":
            self._refused_ticks = 0
        action = np.zeros(8)
        action[7] = self._gripper or 0.0
        return TeleopCommand(action, state, message, None if inp is None else inp.time, None, action[None],
                             action[None], time.perf_counter() - start)

    def _solve_nearer(self, target: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, str, bool]:
        """The start check's IK from the robot's joints q (7,): of the target and (with
        `use_gripper_symmetry`) its half-turned twin, the reachable solution with the
        smaller largest joint move from q; (q_goal, reason, turned)."""
        q_goal, reason = self._solve(target, q, START_IK_ITERATIONS)
        if not self.config.use_gripper_symmetry:
            return q_goal, reason, False
        q_turned, reason_turned = self._solve(flip_about_approach(target[None])[0], q, START_IK_ITERATIONS)
        if reason_turned or (not reason and np.abs(q_goal - q).max() <= np.abs(q_turned - q).max()):
            return q_goal, reason, False
        return q_turned, "", True

    def _solve(self, target: np.ndarray, q_warm: np.ndarray, iterations: int) -> tuple[np.ndarray, str]:
        """IK of the target warm-started at q_warm; a reason when it is unreachable."""
        q_goal, _ = self.solver.solve(target, q_warm, iterations)
        pos, rot = pose_errors(self.solver.model, q_goal[None], target[None])
        if pos[0] > self.config.reach_position or rot[0] > self.config.reach_rotation:
            return q_goal, (f"target unreachable from here: the IK stops {pos[0] * 100:.1f} cm / "
                            f"{np.degrees(rot[0]):.1f} deg from it (limits {self.config.reach_position * 100:g} cm / "
                            f"{np.degrees(self.config.reach_rotation):g} deg)")
        return q_goal, ""
