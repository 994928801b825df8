"""A real Franka (FR3 or Panda) behind the executor's `RobotEnvironment`, on franky.

`FrankaRobot(FrankaConfig(ip=...))` connects with franky-control (libfranka 0.21,
robot server 10) and reads from the connected robot:
- its kinematic model: the URDF the robot serves (`franky.Robot.model_urdf`, "fr3" or
  "panda") with the TCP at the flange times the robot's `F_T_EE` (the Franka Hand's
  0.1034 m and -45 deg); the same frame as `panda_hand_tcp` of the simulator's model;
- its limits: joint positions from that URDF, velocities and accelerations from
  `joint_velocity_limit.max` and `joint_acceleration_limit.max` (see `robot.safety`).

Every command passes the one safety layer (`self.safety`, realtime: its watchdog runs
one period after each motion's own end, as a backstop that halts the arm if the motion
has not ended by itself).
Then, per control period (15 Hz):
- the state is read once (q, dq, gripper width; the TCP pose is the model's FK of the
  measured q, which on hardware is the robot's own O_T_EE; franky-sim computes its
  O_T_EE from the commanded joints): one observation per period;
- the 7 joint velocities go out as an asynchronous `JointVelocityMotion` lasting
  `motion_periods` (2) control periods: the next command preempts it; if none comes the
  motion ends and the robot stops by itself (franky ramps the velocity down within its
  limits);
- the gripper follows the closing command's edges: closing >= `close_at` grasps
  (width 0, any object up to the full opening), below it the fingers open to
  (1 - closing) * max width.
`step` waits for the period boundary on the robot's own clock (`clock()`: real time on
hardware; franky-sim's simulated time runs slower than real time on a loaded machine),
so a caller that is faster than 15 Hz is paced and one that is slower makes the robot
stop between commands (the motion's end, and the safety layer's watchdog, which counts
in the same clock).

Moving to the start: `reset(q)` moves slowly (`start_speed` of the robot's dynamics)
to q only if that exact q was confirmed first (`confirm_start(q)` or
`begin_session(confirmed_start=q)`), which the studio does after the operator
confirmed the rollout in the UI; otherwise it refuses. A move interrupted by the
e-stop raises `EmergencyStopError`.

Errors: a reflex or a refused motion raises `RobotFaultError` with the robot's error
text and leaves the robot stopped; nothing recovers on its own. `recover()` is the
explicit recovery (franky's `recover_from_errors`).

A real robot has no object state: observations carry `object_state` full of NaN (not
measured). `success()` is the operator's verdict (`set_success`), False until given.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import pinocchio as pin

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.model import PandaModel
from demodiffusion_core.robot.safety import (
    CommandLimiter,
    EmergencyStopError,
    SafetyLayer,
    SafetyLimits,
    WorkspaceBox,
)
from demodiffusion_core.types import NUM_ARM_JOINTS

#: Size of the object state the executor's features expect (NaN on a real robot).
OBJECT_STATE_DIM = 11
TCP_FRAME = "franky_tcp"


#: What runs on a real robot: kinematic retargeting (and teleoperation, outside the executor).
REAL_ROBOT_METHODS = ("kinematic",)
#: Why the policy methods do not (shown as the error).
NO_OBJECT_STATE = ("the bundled policy is state-based: it observes the task objects' poses (object_state, "
                   "11 values) that only the simulator knows, and a real robot does not measure them; "
                   "run method 'kinematic' (retargeting alone) or teleoperation on the real robot, or "
                   "policy / demodiffusion in simulation. Policy or DemoDiffusion on hardware needs a policy "
                   "whose observations the robot provides (images)")


class RobotFaultError(RuntimeError):
    """The robot refused a command or stopped with an error (reflex, limits, network);
    `FrankaRobot.recover()` clears it."""


def franky_available() -> bool:
    """True if franky-control can be imported (the `franky` extra)."""
    try:
        import franky  # noqa: F401
    except ImportError:
        return False
    return True


def _franky() -> Any:
    try:
        import franky
    except ImportError as exc:
        raise RuntimeError("franky-control is not installed: install the 'franky' extra "
                           "(pip install -e '.[franky]', which `make install` does)") from exc
    return franky


@dataclass(frozen=True)
class FrankaConfig:
    """How to connect to and drive a Franka.

    Attributes:
        ip: the robot's FCI address (the control box), e.g. "172.16.0.2"; "127.0.0.1"
            for franky-sim.
        realtime_ignore: connect with `RealtimeConfig.Ignore` (no PREEMPT_RT kernel
            needed: franky-sim, development machines); False enforces the real-time
            kernel libfranka wants on hardware.
        control_hz: DROID action rate, Hz.
        motion_periods: each velocity command lasts this many control periods, then
            the robot stops by itself unless a next command came.
        start_speed: relative dynamics factor (0, 1] of the move to the start.
        gripper: drive the Franka Hand (False for an arm without it).
        close_at: a closing command at least this grasps.
        gripper_speed: finger speed, m/s.
        grasp_force: grasp force, N.
        workspace, table_z, floor_clearance, max_tcp_speed, joint_margin: the safety
            layer's settings (see `robot.safety.SafetyLimits`); measure the table's
            height in the robot base frame before the first run.
        connect_timeout: seconds to wait for the robot to answer a connection.
    """

    ip: str
    realtime_ignore: bool = True
    control_hz: float = 15.0
    motion_periods: float = 2.0
    start_speed: float = 0.1
    gripper: bool = True
    close_at: float = 0.5
    gripper_speed: float = 0.05
    grasp_force: float = 20.0
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    table_z: float = 0.0
    floor_clearance: float = 0.01
    max_tcp_speed: float = 0.5
    joint_margin: float = 0.05
    connect_timeout: float = 10.0

    def __post_init__(self) -> None:
        if not self.ip:
            raise ValidationError("ip: empty, expected the robot's address (e.g. 172.16.0.2)")
        if not 0 < self.start_speed <= 1:
            raise ValidationError(f"start_speed: {self.start_speed}, expected a factor in (0, 1]")
        if not self.motion_periods >= 1:
            raise ValidationError(f"motion_periods: {self.motion_periods}, expected at least 1 control period")
        if not 0 < self.close_at <= 1:
            raise ValidationError(f"close_at: {self.close_at}, expected a closing in (0, 1]")


def _connect(make: Any, timeout: float, what: str) -> Any:
    """`make()` with a timeout: a robot that already has a client (the studio holds
    it) does not answer a second one, and libfranka would wait forever."""
    box: dict = {}

    def run() -> None:
        try:
            box["value"] = make()
        except Exception as exc:  # handed to the caller
            box["error"] = exc

    thread = threading.Thread(target=run, name="franka-connect", daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        raise TimeoutError(f"{what} did not answer within {timeout:.0f} s: is another program connected to it "
                           "(the studio, another robot check)? One client at a time")
    if "error" in box:
        raise box["error"]
    return box["value"]


class ConnectedArmModel(PandaModel):
    """The kinematic model of the connected arm: its own URDF plus the TCP at
    flange * F_T_EE. Same interface as `PandaModel` (fk, Jacobian, limits, IK)."""

    def __init__(self, urdf: str, flange_T_tcp: np.ndarray, flange: str = "link8") -> None:  # noqa: D107
        model = pin.buildModelFromXML(urdf)
        if model.nq != NUM_ARM_JOINTS:
            raise ValidationError(f"robot URDF: {model.nq} joints, expected a 7-joint Franka arm")
        if not model.existFrame(flange):
            raise ValidationError(f"robot URDF: no frame {flange!r} (the flange)")
        parent = model.frames[model.getFrameId(flange)]
        placement = parent.placement * pin.SE3(np.asarray(flange_T_tcp, dtype=np.float64))
        model.addFrame(pin.Frame(TCP_FRAME, parent.parentJoint, model.getFrameId(flange), placement, pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()
        self.tcp_frame_id = model.getFrameId(TCP_FRAME)
        self.name = model.name


@dataclass(frozen=True, eq=False)
class FrankaState:
    """The arm's state read once per control period.

    Attributes:
        time: the robot's clock at the read, seconds.
        q, dq: (7,) joints, rad and rad/s.
        gripper_opening: finger width over the maximum, in [0, 1] (1 = open).
        tcp_pose: (4, 4) the TCP in the base frame (FK of q on the robot's model), metres.
    """

    time: float
    q: np.ndarray
    dq: np.ndarray
    gripper_opening: float
    tcp_pose: np.ndarray


@dataclass(frozen=True, eq=False)
class FrankaObservation:
    """What the executor reads: the state, no object state (NaN, 11), the prompt."""

    robot: FrankaState
    object_state: np.ndarray
    prompt: str


class _FrankyArm:
    """The franky calls; takes actions that already passed the safety layer."""

    def __init__(self, config: FrankaConfig, robot: Any, gripper: Any, kinematics: PandaModel) -> None:
        self.config = config
        self.robot = robot
        self.kinematics = kinematics
        self.gripper = gripper
        self.period = 1.0 / config.control_hz
        self.max_width = float(gripper.max_width) if gripper is not None else 0.08
        self.prompt = ""
        self.confirmed_start: np.ndarray | None = None
        self._stop = threading.Event()
        #: Serialises sending a motion with `halt()`: a halt from another thread lands
        #: either before the send (which then sees `may_send` false) or after it (and
        #: stops what was sent); never between the check and the send.
        self._send_lock = threading.Lock()
        #: Asked under that lock right before a velocity motion goes out: False (the
        #: e-stop engaged while this step waited for its period) sends nothing.
        self.may_send: Callable[[], bool] = lambda: True
        self._next_time = 0.0
        self._gripper_target: tuple[bool, float] | None = None
        self._last_velocity = np.zeros(NUM_ARM_JOINTS)
        self._last_sent = -np.inf
        self._gripper_future: Any = None

    # ------------------------------------------------------------------ state

    def clock(self) -> float:
        """The robot's own clock, seconds (real time on hardware; franky-sim's simulated
        time, which runs slower than real time on a loaded machine)."""
        return float(self.robot.state.time.to_sec())

    def observe(self) -> FrankaObservation:
        s = self.robot.state
        width = float(self.gripper.width) if self.gripper is not None else self.max_width
        q = np.array(s.q, dtype=np.float64)
        state = FrankaState(time=float(s.time.to_sec()), q=q, dq=np.array(s.dq, dtype=np.float64),
                            gripper_opening=float(np.clip(width / self.max_width, 0.0, 1.0)),
                            tcp_pose=self.kinematics.fk(q))
        return FrankaObservation(state, np.full(OBJECT_STATE_DIM, np.nan), self.prompt)

    def command_reference(self) -> np.ndarray:
        """The joints a new command starts from (7,) rad: the motion generator's desired
        position q_d, advanced by the command still in flight for one period. Measured
        on franky-sim: a command takes effect about one period after it is sent (the arm
        ran on at the previous command: 3.023 rad where the layer aimed at 3.001 near
        joint 7's limit), so the limits are checked one period further ahead; q_d, not
        the measured q, because the arm converges to it (it lags by up to ~0.01 rad)."""
        s = self.robot.state
        in_flight = self._last_velocity if self.clock() < self._last_sent + self.config.motion_periods * self.period else 0.0
        return np.array(s.q_d, dtype=np.float64) + in_flight * self.period

    def _wait_until(self, robot_time: float) -> None:
        """Sleep until the robot's clock reaches `robot_time` (paces the control loop)."""
        while self.clock() < robot_time:
            time.sleep(0.002)

    def _join(self, timeout: float) -> bool:
        """Wait for the running motion to end (True when none runs). A motion that a stop
        (halt, e-stop) preempted is reported by franky as preempted: that is an end."""
        franky = _franky()
        try:
            return bool(self.robot.join_motion(timeout=timeout))
        except franky.ControlException as exc:
            if "preempted" not in str(exc):
                raise
            return True

    def _move(self, motion: Any) -> None:
        """Send a motion asynchronously. After a stop (halt, watchdog) franky reports the
        stopped motion as preempted on the next command: that one is sent again."""
        franky = _franky()
        try:
            self.robot.move(motion, asynchronous=True)
        except franky.ControlException as exc:
            if "preempted" not in str(exc):
                raise
            self.robot.move(motion, asynchronous=True)

    def _check_errors(self, what: str, exc: BaseException | None = None) -> None:
        if exc is None and not self.robot.has_errors:
            return
        s = self.robot.state
        detail = f"{type(exc).__name__}: {exc}; " if exc is not None else ""
        raise RobotFaultError(f"{what} failed: {detail}robot errors {s.current_errors}, last motion errors "
                              f"{s.last_motion_errors}; the robot is stopped: check it, then recover() "
                              "(POST /api/robot/recover) before moving it again") from exc

    # ------------------------------------------------------------------ RobotEnvironment (raw)

    def reset(self, q: np.ndarray | None) -> FrankaObservation:
        franky = _franky()
        if q is None:
            raise ValidationError("q: a real robot's reset needs the start configuration (7,) rad")
        if self.confirmed_start is None or not np.allclose(q, self.confirmed_start, rtol=0.0, atol=1e-6):
            raise ValidationError("the move to the start configuration was not confirmed: confirm_start(q) with the "
                                  "same q after the operator checked the workspace (the studio asks first)")
        self.confirmed_start = None  # one confirmation, one move
        self._stop.clear()
        self._gripper_command(False, self.max_width, wait=True)
        try:
            # franky cannot switch motion types while one runs: let the last velocity command
            # end (it lasts `motion_periods`), then move
            self._join(5.0)
            with self._send_lock:  # a halt that came since this reset began: no move
                if not self._stop.is_set():
                    self._move(franky.JointMotion(np.asarray(q, dtype=np.float64),
                                                  relative_dynamics_factor=self.config.start_speed))
            while not self._join(0.05):
                if self._stop.is_set():
                    break
            self._settle(q)
        except Exception as exc:  # franky's Command/Control exceptions
            self._check_errors("moving to the start configuration", exc)
        if self._stop.is_set():
            raise EmergencyStopError("the move to the start configuration was stopped")
        self._check_errors("moving to the start configuration")
        self._next_time = self.clock()
        return self.observe()

    def _settle(self, q: np.ndarray, seconds: float = 2.0, speed: float = 0.01) -> None:
        """After the move, wait (robot time, at most `seconds`) until the arm is at rest
        (every |dq| below `speed` rad/s): the motion generator finishes before the arm
        has caught up with it."""
        end = self.clock() + seconds
        while self.clock() < end and not self._stop.is_set():
            if np.abs(np.array(self.robot.state.dq)).max() < speed:
                return
            time.sleep(0.01)

    def step(self, safe_action: np.ndarray) -> FrankaObservation:
        franky = _franky()
        self._wait_until(self._next_time)
        self._next_time = max(self.clock(), self._next_time) + self.period
        velocity = np.asarray(safe_action[:NUM_ARM_JOINTS], dtype=np.float64)
        duration_ms = int(math.ceil(self.config.motion_periods * self.period * 1000))
        with self._send_lock:
            if not self.may_send():  # stopped while this step waited for its period: nothing goes out
                return self.observe()
            try:
                self._move(franky.JointVelocityMotion(velocity, franky.Duration(duration_ms)))
                self._last_velocity, self._last_sent = velocity, self.clock()
            except Exception as exc:
                self._check_errors("a joint velocity command", exc)
        closing = float(safe_action[NUM_ARM_JOINTS])
        self._gripper_command(closing >= self.config.close_at, (1.0 - closing) * self.max_width)
        self._check_errors("a joint velocity command")
        return self.observe()

    def halt(self) -> None:
        """Stop any motion now (any thread)."""
        self._stop.set()
        with self._send_lock:
            if self.robot is None:  # closed
                return
            try:
                self.robot.stop()
            except Exception:  # nothing running, or already faulted: it is stopped either way
                pass

    def success(self) -> bool:
        return False

    # ------------------------------------------------------------------ gripper

    def _gripper_command(self, grasp: bool, width: float, wait: bool = False) -> None:
        """Send a grasp or an opening when the command changed (5 mm for openings); while
        the previous gripper command still runs, the change is sent at a later step."""
        if self.gripper is None:
            return
        last = self._gripper_target
        if not wait and last is not None and last[0] == grasp and (grasp or abs(last[1] - width) < 0.005):
            return
        if self._gripper_future is not None and not self._gripper_future.wait(10.0 if wait else 0.0):
            return
        self._gripper_target = (grasp, width)
        if grasp:
            self._gripper_future = self.gripper.grasp_async(0.0, self.config.gripper_speed, self.config.grasp_force,
                                                            epsilon_inner=0.005, epsilon_outer=self.max_width)
        else:
            self._gripper_future = self.gripper.move_async(float(np.clip(width, 0.0, self.max_width)),
                                                           self.config.gripper_speed)
        if wait:
            self._gripper_future.wait(10.0)


class FrankaRobot:
    """A connected Franka as a `RobotEnvironment` (see the module docstring).

    Args:
        config: address and settings.
        robot, gripper: already connected franky objects (tests); None connects.
    """

    def __init__(self, config: FrankaConfig, *, robot: Any = None, gripper: Any = None) -> None:
        franky = _franky()
        self.config = config
        if robot is None:
            rt = franky.RealtimeConfig.Ignore if config.realtime_ignore else franky.RealtimeConfig.Enforce
            try:
                robot = _connect(lambda: franky.Robot(config.ip, realtime_config=rt), config.connect_timeout,
                                 f"the Franka at {config.ip}")
            except Exception as exc:
                raise RobotFaultError(f"cannot connect to the Franka at {config.ip}: {type(exc).__name__}: {exc}; "
                                      "check the address, that FCI is enabled in Desk and the brakes are open"
                                      + ("" if config.realtime_ignore else
                                         ", and that this machine runs a real-time kernel")) from exc
        if gripper is None and config.gripper:
            try:
                gripper = _connect(lambda: franky.Gripper(config.ip), config.connect_timeout,
                                   f"the Franka Hand at {config.ip}")
            except Exception as exc:
                raise RobotFaultError(f"cannot connect to the Franka Hand at {config.ip}: {exc}; "
                                      "connect with gripper=False for an arm without it") from exc
        state = robot.state
        self.model = ConnectedArmModel(robot.model_urdf, np.array(state.F_T_EE.matrix))
        urdf = self.model.limits
        self.limits = SafetyLimits(
            lower=urdf.lower, upper=urdf.upper,
            # franky refuses a waypoint at its maximum once round-off puts it a hair above: keep 1e-4 below
            velocity=(1 - 1e-4) * np.minimum(urdf.velocity, np.array(robot.joint_velocity_limit.max, dtype=np.float64)),
            acceleration=np.array(robot.joint_acceleration_limit.max, dtype=np.float64),
            joint_margin=config.joint_margin, workspace=config.workspace, table_z=config.table_z,
            floor_clearance=config.floor_clearance, max_tcp_speed=config.max_tcp_speed,
            source=f"the connected robot at {config.ip}: its URDF ({self.model.name}) and franky's joint limits",
        )
        self._arm = _FrankyArm(config, robot, gripper, ConnectedArmModel(robot.model_urdf, np.array(state.F_T_EE.matrix)))
        joints = tuple(f"joint{i}" for i in range(1, 8))
        #: The one safety layer every command to this robot passes.
        self.safety = SafetyLayer(self._arm, CommandLimiter(self.limits, ConnectedArmModel(robot.model_urdf,
                                  np.array(state.F_T_EE.matrix)), config.control_hz),
                                  realtime=True, watchdog_periods=config.motion_periods + 1, joint_names=joints)
        self._arm.may_send = self.estop_guard(self.safety)
        self._verdict = False

    @staticmethod
    def estop_guard(safety: SafetyLayer) -> Callable[[], bool]:
        """The arm's `may_send`: False once `safety`'s e-stop is engaged, so a step that
        was waiting for its period when the e-stop came sends nothing after the halt."""
        return lambda: not safety.estopped

    @property
    def robot(self) -> Any:
        """The franky Robot (read-only use: commands go through `step`)."""
        return self._arm.robot

    @property
    def gripper(self) -> Any:
        return self._arm.gripper

    @property
    def model_name(self) -> str:
        """"fr3" or "panda", from the robot's own URDF."""
        return self.model.name

    # ------------------------------------------------------------------ sessions

    def begin_session(self, prompt: str = "", confirmed_start: np.ndarray | None = None) -> None:
        """Start a session: the prompt observations carry, and the start configuration
        the operator confirmed (None: no move to a start is allowed)."""
        self._arm.prompt = prompt
        self._verdict = False
        self._arm.confirmed_start = None if confirmed_start is None else np.array(confirmed_start, dtype=np.float64)

    def confirm_start(self, q: np.ndarray) -> None:
        """The operator confirmed the move to q (7,) rad: the next `reset(q)` may go there."""
        self._arm.confirmed_start = self.limits.check_joints(q, self.safety.joint_names)

    def set_success(self, success: bool) -> None:
        """The operator's verdict on the episode (`success()`)."""
        self._verdict = bool(success)

    def recover(self) -> None:
        """Explicit error recovery (franky `recover_from_errors`)."""
        if not self._arm.robot.recover_from_errors():
            raise RobotFaultError(f"recovery failed: robot errors {self._arm.robot.state.current_errors}; "
                                  "check the robot (Desk) and try again")

    # ------------------------------------------------------------------ RobotEnvironment

    def reset(self, q: np.ndarray | None = None) -> FrankaObservation:
        """Move slowly to the confirmed start q (7,) rad (see the module docstring)."""
        return self.safety.reset(q)

    def step(self, action: np.ndarray) -> FrankaObservation:
        """One DROID action (8,) through the safety layer, then to the robot."""
        return self.safety.step(action)

    def observe(self) -> FrankaObservation:
        return self._arm.observe()

    def success(self) -> bool:
        return self._verdict

    def halt(self) -> None:
        self._arm.halt()

    def ik_solver(self) -> Any:
        """An IK solver on the connected arm's model (its joint limits)."""
        from demodiffusion_core.robot.ik import IKSolver

        return IKSolver(ConnectedArmModel(self.robot.model_urdf, np.array(self.robot.state.F_T_EE.matrix)))

    def describe(self) -> dict:
        """JSON-ready: connection, model, limits, q (for `robot check`)."""
        obs = self.observe()
        return {
            "connection": {"ip": self.config.ip, "realtime": "ignore" if self.config.realtime_ignore else "enforce",
                           "connected": True, "has_errors": bool(self.robot.has_errors),
                           "gripper": self.gripper is not None},
            "model": self.model_name,
            "limits": self.limits.describe(),
            "q": obs.robot.q.tolist(),
            "tcp_position": obs.robot.tcp_pose[:3, 3].tolist(),
            "gripper_opening": obs.robot.gripper_opening,
        }

    def close(self) -> None:
        """Stop the arm and drop the connection (the robot accepts another client then)."""
        if self._arm.robot is None:
            return
        self.halt()
        self.safety.close()
        self._arm.robot = self._arm.gripper = None
