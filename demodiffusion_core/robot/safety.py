"""The one safety layer between every command and every robot, simulated or real.

`SafetyLayer` wraps any `RobotEnvironment` (the MuJoCo arm inside `sim.robot.SimRobot`,
the Franka arm inside `robot.franka.FrankaRobot`) and is the only way a DROID action
reaches it. Each `step(action)`:

1. refuses a malformed action (wrong shape, not numbers, NaN/inf, gripper outside
   [0, 1]) with a `ValidationError` and sends nothing: a real arm then stops by its
   watchdog, a simulated one does not move;
2. after an e-stop (`estop()`, from any thread: it halts the robot at once) sends zero
   joint velocity (the gripper keeps its last command) and raises
   `EmergencyStopError`, on every later step too, until `release_estop()` is called
   explicitly. A robot that can halt (`halt()`, the real arm) is halted again instead
   of being sent a zero-velocity motion: franky would start that motion from the
   velocity commanded before the stop and ramp down from there, moving the arm again;
3. limits the 7 joint velocities with `CommandLimiter.limit`, in this order:
   - velocity: clipped to the model's velocity limit per joint;
   - joint position: near a limit the speed toward it is capped at
     `limit_approach_rate` times the room left (smooth braking);
   - workspace box and table floor: the TCP after the period is predicted from the
     reference joints with the TCP Jacobian (p + R J v / rate); the outward part of
     the motion is removed by a damped least-squares correction with zero angular
     change (motion along the wall continues), the command then scaled uniformly
     back under the velocity limits; a TCP already outside is brought back at
     `workspace_return_speed`;
   - acceleration: within `acceleration * period` of the previous command (of zero
     after a reset, an e-stop or a watchdog stop);
   - TCP speed: the predicted TCP linear speed is scaled down uniformly to
     `max_tcp_speed` (after the acceleration clip, which acts per joint and could
     otherwise raise the TCP speed again);
   - last, the hard position limits: the joint target after the period is clipped
     `joint_margin` inside the joint limits, and its TCP is checked by exact FK and
     the step shortened (bisection) so that the TCP stops at the boundary, which
     saturated commands cannot defeat (the linear prediction alone can be).
   The TCP speed and position limits come after the acceleration limit, so they win
   over it: a stop at a wall may brake harder than the acceleration limit (a safety
   stop, not a motion);
4. passes the limited action to the wrapped environment and records a
   `SafetyReport` (what was asked, what was sent, which limits acted).

Watchdog: for a real-time robot (`realtime=True`) no command for more than
`watchdog_periods` control periods calls the wrapped environment's `halt()` (at once,
from the watchdog thread), and the next command starts again from rest (its
acceleration limit counts from zero). A simulated robot moves only inside `step`, so
it needs no watchdog and runs deterministically whatever the wall-clock time.

The limits (`SafetyLimits`) and their sources:
- joint position lower/upper, velocity: the URDF of the model in use (the
  `example-robot-data` Panda in simulation; on a real robot the URDF the robot itself
  serves, `franky.Robot.model_urdf`, and its `joint_velocity_limit`);
- acceleration: Franka's datasheet values, [15, 7.5, 10, 12.5, 15, 20, 20] rad/s^2 for
  both the Panda and the FR3 (`FRANKA_JOINT_ACCELERATION`); on a real robot
  `franky.Robot.joint_acceleration_limit`, which reports the same;
- joint margin 0.01 rad, workspace box, table floor (table plane z + 1 cm clearance:
  the fingertips sit 9.5 mm beyond the TCP), TCP speed 1.0 m/s (Franka's Cartesian
  limit is 1.7 m/s): this project's choices, parameters of `SafetyLimits`.

Shapes and units: joints (7,) radians, velocities rad/s, positions metres in the robot
base frame (z up), actions (8,) = 7 joint velocities + gripper closing in [0, 1].
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np
import pinocchio as pin

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.types import ACTION_DIM, NUM_ARM_JOINTS

_ACTION_LAYOUT = "7 joint velocities (rad/s) then the gripper closing in [0, 1]"
#: Franka's joint acceleration limits, rad/s^2 (datasheet; the same for Panda and FR3,
#: and what `franky.Robot.joint_acceleration_limit` reports).
FRANKA_JOINT_ACCELERATION = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
#: The names of the limits a `SafetyReport` may say acted on a command.
LIMIT_NAMES = ("velocity", "acceleration", "joint_limit", "workspace", "tcp_speed")


class EmergencyStopError(RuntimeError):
    """A command arrived while the e-stop is engaged; zero velocity was sent instead."""


class ArmKinematics(Protocol):
    """What the limiter needs of a kinematic model (`robot.model.PandaModel` has it)."""

    def fk(self, q: np.ndarray) -> np.ndarray: ...

    def tcp_placement_and_jacobian(self, q: np.ndarray) -> tuple[pin.SE3, np.ndarray]: ...


@dataclass(frozen=True)
class WorkspaceBox:
    """Axis-aligned box (robot base frame, metres) the TCP must stay in.

    The default leaves 15 cm around the base and reaches 80 cm up; its floor is the
    table's (see `SafetyLimits.table_z`).

    Attributes:
        lower: (x, y, z) minimum, metres.
        upper: (x, y, z) maximum, metres.
    """

    lower: tuple[float, float, float] = (0.15, -0.6, 0.01)
    upper: tuple[float, float, float] = (0.85, 0.6, 0.8)

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo >= hi):
            raise ValidationError(f"workspace: lower {self.lower}, upper {self.upper}; expected 3 values each, lower < upper")


def _vector(name: str, value: object, positive: bool = False) -> np.ndarray:
    v = np.array(value, dtype=np.float64)
    if v.shape != (NUM_ARM_JOINTS,) or not np.all(np.isfinite(v)) or (positive and np.any(v <= 0)):
        kind = "positive finite" if positive else "finite"
        raise ValidationError(f"{name}: {value!r}, expected {NUM_ARM_JOINTS} {kind} values")
    v.setflags(write=False)
    return v


@dataclass(frozen=True, eq=False)
class SafetyLimits:
    """Every limit the safety layer enforces (sources in the module docstring).

    Attributes:
        lower, upper: (7,) joint position limits, radians.
        velocity: (7,) joint velocity limits, rad/s.
        acceleration: (7,) joint acceleration limits, rad/s^2.
        joint_margin: the joint targets stay this far inside [lower, upper], radians.
        workspace: the box the TCP stays in.
        table_z: height of the table plane in the robot base frame, metres.
        floor_clearance: the TCP stays this far above the table plane, metres.
        max_tcp_speed: largest TCP linear speed, m/s.
        limit_approach_rate: near a joint limit the speed toward it is at most this
            times the room left, 1/s (5: 0.2 rad from the limit, at most 1 rad/s).
        workspace_damping: damping of the least-squares workspace correction.
        workspace_return_speed: speed at which a TCP found outside the box is
            brought back, m/s.
        source: where the joint limits came from (shown by `robot check`).
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray = field(default_factory=lambda: np.array(FRANKA_JOINT_ACCELERATION))
    joint_margin: float = 0.01
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    table_z: float = 0.0
    floor_clearance: float = 0.01
    max_tcp_speed: float = 1.0
    limit_approach_rate: float = 5.0
    workspace_damping: float = 0.01
    workspace_return_speed: float = 0.05
    source: str = ""

    def __post_init__(self) -> None:
        for name in ("lower", "upper"):
            object.__setattr__(self, name, _vector(name, getattr(self, name)))
        for name in ("velocity", "acceleration"):
            object.__setattr__(self, name, _vector(name, getattr(self, name), positive=True))
        if np.any(self.upper - self.lower <= 2 * self.joint_margin) or self.joint_margin < 0:
            raise ValidationError(f"joint_margin: {self.joint_margin} rad, expected >= 0 and less than half of every joint range")
        for name in ("max_tcp_speed", "limit_approach_rate", "workspace_return_speed"):
            if not getattr(self, name) > 0:
                raise ValidationError(f"{name}: {getattr(self, name)}, expected a positive number")

    @property
    def box_lower(self) -> np.ndarray:
        """(3,) lower corner of the allowed TCP region: the box, raised to the table floor."""
        lower = np.array(self.workspace.lower, dtype=np.float64)
        lower[2] = max(lower[2], self.table_z + self.floor_clearance)
        return lower

    @property
    def box_upper(self) -> np.ndarray:
        return np.array(self.workspace.upper, dtype=np.float64)

    def check_joints(self, q: np.ndarray, names: tuple[str, ...] | None = None) -> np.ndarray:
        """Return q (7,) as float64 if every joint is within its limits, else raise
        a ValidationError naming the first joint outside."""
        q = np.array(q, dtype=np.float64)
        if q.shape != (NUM_ARM_JOINTS,) or not np.all(np.isfinite(q)):
            raise ValidationError(f"q: {q!r}, expected {NUM_ARM_JOINTS} finite joint positions in radians")
        bad = np.flatnonzero((q < self.lower - 1e-9) | (q > self.upper + 1e-9))
        if bad.size:
            i = int(bad[0])
            name = names[i] if names else f"joint {i + 1}"
            raise ValidationError(f"q: {name} = {q[i]:.4f} rad, expected within [{self.lower[i]}, {self.upper[i]}]")
        return q

    def describe(self) -> dict:
        """JSON-ready form (for `robot check` and the API)."""
        return {
            "source": self.source,
            "lower": self.lower.tolist(), "upper": self.upper.tolist(),
            "velocity": self.velocity.tolist(), "acceleration": self.acceleration.tolist(),
            "joint_margin": self.joint_margin,
            "workspace": {"lower": self.box_lower.tolist(), "upper": self.box_upper.tolist()},
            "table_z": self.table_z, "floor_clearance": self.floor_clearance,
            "max_tcp_speed": self.max_tcp_speed,
        }


def validate_action(action: object) -> np.ndarray:
    """Check a DROID action and return it as a (8,) float64 array.

    Raises:
        ValidationError: wrong shape, non-numeric, NaN/inf, or gripper outside [0, 1].
    """
    try:
        a = np.array(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"action: cannot be read as float64 ({exc}); expected ({ACTION_DIM},): {_ACTION_LAYOUT}") from exc
    if a.shape != (ACTION_DIM,):
        raise ValidationError(f"action: shape {a.shape}, expected ({ACTION_DIM},): {_ACTION_LAYOUT}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValidationError(
            f"action: non-finite value {a[bad[0]]} at index {bad[0]}; expected finite numbers ({_ACTION_LAYOUT})"
        )
    if not 0.0 <= a[NUM_ARM_JOINTS] <= 1.0:
        raise ValidationError(f"action: gripper closing {a[NUM_ARM_JOINTS]} at index {NUM_ARM_JOINTS}, expected a value in [0, 1]")
    return a


@dataclass(frozen=True, eq=False)
class LimitedCommand:
    """One command after the limiter.

    Attributes:
        velocity: (7,) joint velocities to apply over the period, rad/s.
        target: (7,) the reference joints plus velocity * period, radians.
        limited: names (from `LIMIT_NAMES`) of the limits that changed the command.
    """

    velocity: np.ndarray
    target: np.ndarray
    limited: tuple[str, ...]


class CommandLimiter:
    """The velocity, acceleration, joint, workspace, floor and TCP-speed limits of one
    control period (see the module docstring). Deterministic; owns a kinematic model,
    so use one instance per thread."""

    def __init__(self, limits: SafetyLimits, kinematics: ArmKinematics, control_hz: float = 15.0) -> None:
        if not control_hz > 0:
            raise ValidationError(f"control_hz: {control_hz}, expected a positive rate in Hz")
        self.limits = limits
        self.kinematics = kinematics
        self.period = 1.0 / control_hz

    def limit(self, reference: np.ndarray, velocity: np.ndarray, previous: np.ndarray) -> LimitedCommand:
        """Limit joint velocities (7,) rad/s commanded from `reference` (7,) rad.

        Args:
            reference: the joints the command starts from (the simulator's position
                target, or the real arm's measured joints).
            velocity: (7,) the commanded joint velocities, finite.
            previous: (7,) the velocity sent the period before (zeros from rest).
        """
        lim, dt = self.limits, self.period
        flags: list[str] = []

        def note(name: str, before: np.ndarray, after: np.ndarray) -> np.ndarray:
            if name not in flags and not np.allclose(before, after, rtol=0.0, atol=1e-12):
                flags.append(name)
            return after

        v = note("velocity", velocity, np.clip(velocity, -lim.velocity, lim.velocity))
        v = note("joint_limit", v, self._brake_near_limits(reference, v))
        placement, jac = self.kinematics.tcp_placement_and_jacobian(reference)
        v = note("workspace", v, self._limit_to_workspace(placement, jac, v))
        step = lim.acceleration * dt
        v = note("acceleration", v, np.clip(v, previous - step, previous + step))
        v = note("tcp_speed", v, self._limit_tcp_speed(placement, jac, v))
        end = note("joint_limit", reference + v * dt, np.clip(reference + v * dt, lim.lower + lim.joint_margin,
                                                               lim.upper - lim.joint_margin))
        end = note("workspace", end, self._stop_at_workspace(reference, end))
        return LimitedCommand(velocity=(end - reference) / dt, target=end, limited=tuple(flags))

    def _brake_near_limits(self, reference: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        lim = self.limits
        room_up = np.maximum(lim.upper - lim.joint_margin - reference, 0.0)
        room_down = np.maximum(reference - (lim.lower + lim.joint_margin), 0.0)
        return np.clip(velocity, -lim.limit_approach_rate * room_down, lim.limit_approach_rate * room_up)

    def _limit_to_workspace(self, placement: pin.SE3, jac: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Remove the part of `velocity` that would take the TCP out of the box (linear prediction)."""
        lim, dt = self.limits, self.period
        rot, p = placement.rotation, placement.translation
        predicted = p + rot @ (jac[:3] @ velocity) * dt
        back = lim.workspace_return_speed * dt
        lower = np.minimum(lim.box_lower, p + back)  # outside already: come back, at most `back`
        upper = np.maximum(lim.box_upper, p - back)
        allowed = np.clip(predicted, lower, upper)
        if np.allclose(allowed, predicted, rtol=0.0, atol=1e-12):
            return velocity
        twist = np.concatenate([rot.T @ (allowed - predicted) / dt, np.zeros(3)])  # TCP frame
        damping = lim.workspace_damping ** 2 * np.eye(6)
        corrected = velocity + jac.T @ np.linalg.solve(jac @ jac.T + damping, twist)
        ratio = np.max(np.abs(corrected) / lim.velocity)
        return corrected / max(ratio, 1.0)

    def _limit_tcp_speed(self, placement: pin.SE3, jac: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        speed = float(np.linalg.norm(jac[:3] @ velocity))  # the rotation does not change the norm
        return velocity * min(1.0, self.limits.max_tcp_speed / speed) if speed > 0 else velocity

    def workspace_violation(self, q: np.ndarray) -> float:
        """How far (m) the TCP at joints q (7,) lies outside the allowed region (0 inside)."""
        p = self.kinematics.fk(q)[:3, 3]
        return float(np.max(np.maximum(np.maximum(self.limits.box_lower - p, p - self.limits.box_upper), 0.0)))

    def _stop_at_workspace(self, start: np.ndarray, end: np.ndarray, tolerance: float = 0.002) -> np.ndarray:
        """Exact-FK net behind the linear correction: if `end` would put the TCP more
        than `tolerance` m outside the region, and farther out than `start` is, shorten
        the step by bisection so that the TCP stops at the boundary."""
        limit = max(self.workspace_violation(start), tolerance)
        if self.workspace_violation(end) <= limit:
            return end
        lo, hi = 0.0, 1.0
        for _ in range(12):
            mid = (lo + hi) / 2
            if self.workspace_violation(start + mid * (end - start)) <= limit:
                lo = mid
            else:
                hi = mid
        return start + lo * (end - start)


@dataclass(frozen=True, eq=False)
class SafetyReport:
    """What the safety layer did with one command.

    Attributes:
        requested: (8,) the action as asked (after validation).
        sent: (8,) the action passed to the robot.
        limited: names of the limits that changed it (`LIMIT_NAMES`), plus
            "estop" when the e-stop replaced it by zero velocity.
    """

    requested: np.ndarray
    sent: np.ndarray
    limited: tuple[str, ...]


class _Watchdog:
    """Calls `on_expire` once when `kick` is not called again within `timeout` s of
    `clock` (the robot's own clock where it has one: a simulator behind the robot
    protocol may run slower than real time; polled every `poll` wall seconds)."""

    def __init__(self, timeout: float, on_expire: Callable[[], None], clock: Callable[[], float] | None = None,
                 poll: float = 0.005) -> None:
        self.timeout = timeout
        self._on_expire = on_expire
        self._clock = clock or time.monotonic
        self._poll = poll
        self._deadline: float | None = None
        self._cond = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None
        self.expired = 0

    def kick(self) -> None:
        with self._cond:
            self._deadline = self._clock() + self.timeout
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="safety-watchdog", daemon=True)
                self._thread.start()
            self._cond.notify()

    def disarm(self) -> None:
        with self._cond:
            self._deadline = None
            self._cond.notify()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=1.0)

    def _run(self) -> None:
        with self._cond:
            while not self._closed:
                if self._deadline is None:
                    self._cond.wait()
                    continue
                left = self._deadline - self._clock()
                if left > 0:
                    self._cond.wait(min(left, self._poll) if self._clock is not time.monotonic else left)
                    continue
                self._deadline = None
                self.expired += 1
                self._cond.release()
                try:
                    self._on_expire()
                finally:
                    self._cond.acquire()


def find_safety_layer(env: Any) -> "SafetyLayer":
    """The safety layer of an environment: the layer itself, `env.safety` (SimRobot,
    FrankaRobot) or `env.robot.safety` (the simulator's TaskEnv)."""
    for candidate in (env, getattr(env, "safety", None), getattr(getattr(env, "robot", None), "safety", None)):
        if isinstance(candidate, SafetyLayer):
            return candidate
    raise TypeError(f"{type(env).__name__} has no safety layer (expected a SafetyLayer, .safety or .robot.safety)")


def _robot_state(obs: Any) -> Any:
    """The proprioceptive part of an observation (EnvObservation.robot, or the state itself)."""
    return getattr(obs, "robot", obs)


class SafetyLayer:
    """A `RobotEnvironment` around any robot environment; every command passes the
    limits, the e-stop and the watchdog (see the module docstring).

    The wrapped environment takes (8,) actions that are already safe. Optional hooks
    it may have: `command_reference() -> (7,)` the joints a command starts from
    (default: the last observed q); `halt()` stops any motion at once, thread-safe
    (default: nothing to stop, as in simulation); `clock() -> seconds`, the robot's
    own clock, which the watchdog counts in (default: the wall clock); `observe()`, the
    current observation, so that a first command may come without a reset (a real arm
    starts where it stands, as teleoperation does). Attributes the layer does not have
    are read from the wrapped environment.

    Thread safety: `step`/`reset` from one control thread; `estop`, `release_estop`
    and `estopped` from any thread.
    """

    def __init__(self, env: Any, limiter: CommandLimiter, *, realtime: bool = False,
                 watchdog_periods: float = 2.0, joint_names: tuple[str, ...] | None = None) -> None:
        if not watchdog_periods > 0:
            raise ValidationError(f"watchdog_periods: {watchdog_periods}, expected a positive number of control periods")
        self.env = env
        self.limiter = limiter
        self.realtime = realtime
        self.joint_names = joint_names
        self._estop = threading.Event()
        self._estop_reason = ""
        self._previous = np.zeros(NUM_ARM_JOINTS)
        self._gripper = 0.0
        self._last_obs: Any = None
        self.last_report: SafetyReport | None = None
        self.refused = 0
        clock = getattr(env, "clock", None)
        self._watchdog = _Watchdog(watchdog_periods * limiter.period, self._on_watchdog, clock) if realtime else None

    @property
    def limits(self) -> SafetyLimits:
        return self.limiter.limits

    @property
    def control_period(self) -> float:
        return self.limiter.period

    @property
    def watchdog_stops(self) -> int:
        """How many times the watchdog stopped the robot (0 for a simulated one)."""
        return self._watchdog.expired if self._watchdog is not None else 0

    # ------------------------------------------------------------------ e-stop

    @property
    def estopped(self) -> bool:
        return self._estop.is_set()

    @property
    def estop_reason(self) -> str:
        return self._estop_reason

    def estop(self, reason: str = "e-stop") -> None:
        """Engage the e-stop: stop any motion now; every later step sends zero velocity
        and raises `EmergencyStopError` until `release_estop()`. Any thread."""
        self._estop_reason = reason
        self._estop.set()
        halt = getattr(self.env, "halt", None)
        if halt is not None:
            halt()

    def release_estop(self) -> None:
        """Release the e-stop explicitly; the next command starts from rest."""
        self._estop.clear()
        self._estop_reason = ""
        self._previous = np.zeros(NUM_ARM_JOINTS)

    def _check_estop(self) -> None:
        if self._estop.is_set():
            raise EmergencyStopError(f"the e-stop is engaged ({self._estop_reason}); release it to move the robot again")

    # ------------------------------------------------------------------ RobotEnvironment

    def reset(self, q: np.ndarray | None = None, **kwargs: Any) -> Any:
        """Check q (7,) against the joint limits and reset the wrapped environment to it."""
        self._check_estop()
        if q is not None:
            q = self.limits.check_joints(q, self.joint_names)
        if self._watchdog is not None:  # a reset is one long motion of its own
            self._watchdog.disarm()
        obs = self.env.reset(q, **kwargs)
        self._previous = np.zeros(NUM_ARM_JOINTS)
        self._last_obs = obs
        return obs

    def step(self, action: object) -> Any:
        """Apply one DROID action (8,) for one control period, limited; returns the
        wrapped environment's observation."""
        try:
            a = validate_action(action)
        except ValidationError:
            self.refused += 1
            raise
        if self._estop.is_set():
            stop = np.append(np.zeros(NUM_ARM_JOINTS), self._gripper)
            self.last_report = SafetyReport(a, stop, ("estop",))
            halt = getattr(self.env, "halt", None)
            if halt is not None:  # a real arm: stopped, and no new motion may start (it would ramp from the old command)
                halt()
            else:
                self._last_obs = self.env.step(stop)
            self._previous = np.zeros(NUM_ARM_JOINTS)
            self._check_estop()
        reference = self._reference()
        command = self.limiter.limit(reference, a[:NUM_ARM_JOINTS], self._previous)
        sent = np.append(command.velocity, a[NUM_ARM_JOINTS])
        self.last_report = SafetyReport(a, sent, command.limited)
        obs = self.env.step(sent)
        self._previous = command.velocity
        self._gripper = float(a[NUM_ARM_JOINTS])
        self._last_obs = obs
        if self._watchdog is not None:
            self._watchdog.kick()
        return obs

    def success(self) -> bool:
        return bool(self.env.success())

    def close(self) -> None:
        if self._watchdog is not None:
            self._watchdog.close()
        close = getattr(self.env, "close", None)
        if close is not None:
            close()

    def _reference(self) -> np.ndarray:
        hook = getattr(self.env, "command_reference", None)
        if hook is not None:
            return np.asarray(hook(), dtype=np.float64)
        if self._last_obs is None:
            observe = getattr(self.env, "observe", None)  # a real arm starts where it is (teleop)
            if observe is None:
                raise RuntimeError("step before reset: reset the robot first (it gives the joints commands start from)")
            self._last_obs = observe()
        return np.asarray(_robot_state(self._last_obs).q, dtype=np.float64)

    def _on_watchdog(self) -> None:
        self._previous = np.zeros(NUM_ARM_JOINTS)
        halt = getattr(self.env, "halt", None)
        if halt is not None:
            halt()

    def __getattr__(self, name: str) -> Any:
        if name == "env":  # not yet set (during unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.env, name)
