"""`SimRobot`: the simulated Panda behind the DROID action interface.

One action (8,) = 7 joint velocities (rad/s) + gripper closing in [0, 1] (1 = closed),
held for one control period (1/15 s by default). Every action passes the project's one
safety layer first (`demodiffusion_core.robot.safety.SafetyLayer`, `self.safety`):
validation (shape, NaN/inf, gripper range), the e-stop, and the velocity,
acceleration, joint-position, workspace-box, table-floor and TCP-speed limits of the
URDF model. The limits are taken relative to the joint position target, which the arm
is converging to, so the servo's lag does not let the TCP overshoot. Then `step`:

1. integrates the limited velocity into the joint position target over the period.
   The target integrates from the previous target, not from the measured position, so
   commanded displacements add up exactly; before each step it is pulled back to
   within `max_target_lead` of the measured position (anti-windup: an arm blocked by
   contact does not accumulate an ever-growing target and force);
2. runs the physics substeps, ramping the target linearly over the period and
   feeding the velocity forward (ctrl = target + kv/kp * v, so the position
   servo's damping tracks the commanded velocity instead of braking against it);
   the finger targets move toward (1 - closing) * 4 cm at most at the URDF finger
   speed.

`render` uses `mujoco.Renderer` with shadows and reflections off. Rendering is
headless: this module (and `scene`, which it imports first) sets MUJOCO_GL=egl when
the variable is unset, before mujoco is imported. If the process imported mujoco
before this module, the backend it chose then stays in force.
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported

from dataclasses import dataclass, field  # noqa: E402
from types import TracebackType  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from demodiffusion_core.checks import as_array  # noqa: E402
from demodiffusion_core.errors import ValidationError  # noqa: E402
from demodiffusion_core.robot.model import (  # noqa: E402
    ARM_JOINTS,
    FINGER_JOINTS,
    HOME_Q,
    JointLimits,
    PandaModel,
    panda_urdf_path,
)
from demodiffusion_core.robot.safety import (  # noqa: E402  (WorkspaceBox, validate_action: re-exported)
    CommandLimiter,
    SafetyLayer,
    SafetyLimits,
    WorkspaceBox,
    validate_action,
)
from demodiffusion_core.sim.scene import ARM_ACTUATORS, FINGER_ACTUATORS, TCP_SITE  # noqa: E402
from demodiffusion_core.types import NUM_ARM_JOINTS  # noqa: E402

__all__ = ["RobotObservation", "SimRobot", "SimRobotConfig", "WorkspaceBox", "sim_safety_limits", "validate_action"]


@dataclass(frozen=True)
class SimRobotConfig:
    """How `SimRobot` turns DROID actions into physics, and the safety layer's
    settings for it (`sim_safety_limits`; the joint limits are the URDF's).

    Attributes:
        control_hz: action rate, Hz; 1 / control_hz must be a whole number of
            physics timesteps.
        workspace: box the TCP is kept in.
        joint_limit_margin: the position target stays this far inside the URDF
            joint limits, radians.
        max_target_lead: the position target may lead the measured joint position
            by at most this much, radians (anti-windup under contact).
        workspace_damping: damping of the least-squares workspace correction.
        workspace_return_speed: speed at which a TCP found outside the workspace
            box is brought back toward it, m/s.
        limit_approach_rate: near a joint limit, the speed toward it is at most
            this times the remaining distance, 1/s (5: a joint 0.2 rad from its limit
            moves toward it at 1 rad/s at most).
        table_z: the table plane's height, metres (the scene's table top is z = 0);
            the TCP stays 1 cm above it.
        max_tcp_speed: largest TCP linear speed, m/s.
    """

    control_hz: float = 15.0
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    joint_limit_margin: float = 0.01
    max_target_lead: float = 0.05
    workspace_damping: float = 0.01
    workspace_return_speed: float = 0.05
    limit_approach_rate: float = 5.0
    table_z: float = 0.0
    max_tcp_speed: float = 1.0


def sim_safety_limits(config: SimRobotConfig, joints: JointLimits) -> SafetyLimits:
    """The safety layer's limits for the simulated Panda: the URDF's joint limits
    (`PandaModel().limits`), Franka's acceleration limits, the config's box and floor."""
    return SafetyLimits(
        lower=joints.lower, upper=joints.upper, velocity=joints.velocity,
        joint_margin=config.joint_limit_margin, workspace=config.workspace, table_z=config.table_z,
        max_tcp_speed=config.max_tcp_speed, limit_approach_rate=config.limit_approach_rate,
        workspace_damping=config.workspace_damping, workspace_return_speed=config.workspace_return_speed,
        source="URDF: example-robot-data panda.urdf (simulated Panda)",
    )


@dataclass(frozen=True, eq=False)
class RobotObservation:
    """The robot's proprioceptive state at one instant.

    Attributes:
        time: simulation time, seconds.
        q: (7,) arm joint positions, radians.
        dq: (7,) arm joint velocities, rad/s.
        gripper_opening: finger separation over its maximum (8 cm), in [0, 1];
            1 = fully open, 0 = closed (note: the action's gripper value is the
            closing, 1 - opening, as in DROID).
        tcp_pose: (4, 4) float64 pose of the `panda_hand_tcp` frame in the world
            (= robot base) frame, metres.
    """

    time: float
    q: np.ndarray
    dq: np.ndarray
    gripper_opening: float
    tcp_pose: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", as_array("q", self.q, (NUM_ARM_JOINTS,)))
        object.__setattr__(self, "dq", as_array("dq", self.dq, (NUM_ARM_JOINTS,)))
        object.__setattr__(self, "tcp_pose", as_array("tcp_pose", self.tcp_pose, (4, 4)))
        object.__setattr__(self, "time", float(self.time))
        object.__setattr__(self, "gripper_opening", float(self.gripper_opening))


def _finger_velocity_limit() -> float:
    """The URDF's finger joint speed limit, m/s (the reduced PandaModel drops fingers)."""
    full = pin.buildModelFromUrdf(str(panda_urdf_path()))
    return float(full.velocityLimit[full.joints[full.getJointId(FINGER_JOINTS[0])].idx_v])


class _PhysicsArm:
    """The MuJoCo arm as the safety layer sees it: it takes actions already limited."""

    def __init__(self, robot: "SimRobot") -> None:
        self._robot = robot

    def reset(self, q: np.ndarray, gripper_opening: float = 1.0) -> RobotObservation:
        return self._robot._reset_physics(q, gripper_opening)

    def step(self, safe_action: np.ndarray) -> RobotObservation:
        return self._robot._apply(safe_action)

    def command_reference(self) -> np.ndarray:
        return self._robot._command_reference()

    def success(self) -> bool:
        raise NotImplementedError("a bare simulated arm has no task: use sim.task.TaskEnv")


class SimRobot:
    """A Panda in a compiled scene (`demodiffusion_core.sim.scene.build_scene`).

    Owns its `MjData` and its renderers: use one instance per thread, and `close()`
    it (or use it as a context manager) to free the GL resources.
    """

    def __init__(self, model: mujoco.MjModel, config: SimRobotConfig | None = None) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.config = config or SimRobotConfig()
        self._kinematics = PandaModel()
        self.limits: JointLimits = self._kinematics.limits
        self.n_substeps = self._substeps_per_action()
        self._arm_qpos = self._qpos_addresses(ARM_JOINTS)
        self._arm_dof = np.array([model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self._finger_qpos = self._qpos_addresses(FINGER_JOINTS)
        self._arm_act = np.array([model.actuator(a).id for a in ARM_ACTUATORS])
        self._finger_act = np.array([model.actuator(a).id for a in FINGER_ACTUATORS])
        self._feedforward = -model.actuator_biasprm[self._arm_act, 2] / model.actuator_gainprm[self._arm_act, 0]
        self._finger_open = float(model.jnt_range[model.joint(FINGER_JOINTS[0]).id, 1])
        self._finger_speed = _finger_velocity_limit()
        self._tcp_site = model.site(TCP_SITE).id
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._arm_target = np.zeros(NUM_ARM_JOINTS)
        self._finger_target = self._finger_open
        limiter = CommandLimiter(sim_safety_limits(self.config, self.limits), self._kinematics, self.config.control_hz)
        #: The one safety layer every action passes (limits, e-stop); wraps the physics.
        self.safety = SafetyLayer(_PhysicsArm(self), limiter, joint_names=ARM_JOINTS)
        self.reset()

    # ------------------------------------------------------------------ setup

    def _qpos_addresses(self, joints: tuple[str, ...]) -> np.ndarray:
        return np.array([self.model.joint(j).qposadr[0] for j in joints])

    def _substeps_per_action(self) -> int:
        if not self.config.control_hz > 0:
            raise ValidationError(f"control_hz: {self.config.control_hz}, expected a positive rate in Hz")
        ratio = 1.0 / (self.config.control_hz * self.model.opt.timestep)
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-6:
            raise ValidationError(
                f"control period 1/{self.config.control_hz} s is {ratio:.4f} physics timesteps of "
                f"{self.model.opt.timestep} s; expected a whole number"
            )
        return n

    @property
    def control_period(self) -> float:
        """Seconds one action is held for (1 / control_hz)."""
        return 1.0 / self.config.control_hz

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Every camera in the model, in model order."""
        return tuple(self.model.camera(i).name for i in range(self.model.ncam))

    # ------------------------------------------------------------------ state

    def reset(self, q: np.ndarray | None = None, gripper_opening: float = 1.0) -> RobotObservation:
        """Reset the whole scene to its initial state, the arm to q, at rest.

        Args:
            q: (7,) arm joint positions, radians, within the URDF limits
                (default `HOME_Q`).
            gripper_opening: in [0, 1], 1 = open.

        Returns:
            The observation after the reset.

        Raises:
            ValidationError: q outside the joint limits, a bad opening.
            EmergencyStopError: the e-stop is engaged (`safety.release_estop()`).
        """
        q = as_array("q", HOME_Q if q is None else q, (NUM_ARM_JOINTS,))
        if not 0.0 <= gripper_opening <= 1.0:
            raise ValidationError(f"gripper_opening: {gripper_opening}, expected a value in [0, 1]")
        return self.safety.reset(q, gripper_opening=gripper_opening)

    def _reset_physics(self, q: np.ndarray, gripper_opening: float) -> RobotObservation:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._arm_qpos] = q
        self._finger_target = gripper_opening * self._finger_open
        self.data.qpos[self._finger_qpos] = self._finger_target
        self._arm_target = q.copy()
        self.data.ctrl[self._arm_act] = q
        self.data.ctrl[self._finger_act] = self._finger_target
        mujoco.mj_forward(self.model, self.data)
        return self.observe()

    def observe(self) -> RobotObservation:
        """The current arm state and TCP pose (see `RobotObservation`)."""
        d = self.data
        pose = np.eye(4)
        pose[:3, :3] = d.site_xmat[self._tcp_site].reshape(3, 3)
        pose[:3, 3] = d.site_xpos[self._tcp_site]
        opening = np.clip(d.qpos[self._finger_qpos].sum() / (2 * self._finger_open), 0.0, 1.0)
        return RobotObservation(
            time=d.time, q=d.qpos[self._arm_qpos], dq=d.qvel[self._arm_dof],
            gripper_opening=opening, tcp_pose=pose,
        )

    # ------------------------------------------------------------------ action

    def step(self, action: object) -> np.ndarray:
        """Apply one DROID action for one control period, through the safety layer
        (see the module docstring).

        Args:
            action: (8,) 7 joint velocities in rad/s, then the gripper closing in
                [0, 1] (1 = closed).

        Returns:
            (8,) the action as applied: velocities after the safety layer's limits
            (the target's actual change over the period divided by the period), and
            the gripper closing.

        Raises:
            ValidationError: a malformed action (nothing is simulated).
            EmergencyStopError: the e-stop is engaged (the arm was held still).
        """
        self.safety.step(action)
        return self.safety.last_report.sent.copy()

    def _command_reference(self) -> np.ndarray:
        """The previous target (7,) rad, pulled to within `max_target_lead` of the measured q."""
        q_now = self.data.qpos[self._arm_qpos]
        lead = self.config.max_target_lead
        return np.clip(self._arm_target, q_now - lead, q_now + lead)

    def _apply(self, safe_action: np.ndarray) -> RobotObservation:
        """Run one period of an action (8,) that has passed the safety layer."""
        start = self._command_reference()
        velocity = safe_action[:NUM_ARM_JOINTS]
        end = start + velocity * self.control_period
        finger_goal = (1.0 - safe_action[NUM_ARM_JOINTS]) * self._finger_open
        self._run_substeps(start, end, velocity, finger_goal)
        self._arm_target = end
        mujoco.mj_forward(self.model, self.data)
        return self.observe()

    def _run_substeps(self, start: np.ndarray, end: np.ndarray, velocity: np.ndarray, finger_goal: float) -> None:
        n = self.n_substeps
        finger_step = self._finger_speed * self.model.opt.timestep
        for i in range(1, n + 1):
            self.data.ctrl[self._arm_act] = start + (end - start) * (i / n) + self._feedforward * velocity
            self._finger_target += float(np.clip(finger_goal - self._finger_target, -finger_step, finger_step))
            self.data.ctrl[self._finger_act] = self._finger_target
            mujoco.mj_step(self.model, self.data)

    # ------------------------------------------------------------------ images

    def render(self, camera_name: str, width: int = 320, height: int = 240) -> np.ndarray:
        """An RGB image from a named camera, shadows and reflections off.

        Args:
            camera_name: one of `camera_names`.
            width, height: pixels, at most the model's offscreen framebuffer size.

        Returns:
            (height, width, 3) uint8.
        """
        if camera_name not in self.camera_names:
            raise ValidationError(f"camera_name: {camera_name!r}, expected one of {self.camera_names}")
        max_w, max_h = self.model.vis.global_.offwidth, self.model.vis.global_.offheight
        if not (0 < width <= max_w and 0 < height <= max_h):
            raise ValidationError(f"image size: {width}x{height}, expected at most {max_w}x{max_h} (the offscreen buffer)")
        try:
            renderer = self._renderer(int(width), int(height))
        except mujoco.FatalError as exc:
            raise RuntimeError(
                f"cannot create an OpenGL context for rendering ({exc}); MUJOCO_GL is "
                f"{os.environ.get('MUJOCO_GL')!r}: for headless rendering set MUJOCO_GL=egl before "
                "mujoco is first imported (importing demodiffusion_core.sim first does this)"
            ) from exc
        renderer.update_scene(self.data, camera=camera_name)
        return renderer.render()

    def _renderer(self, width: int, height: int) -> mujoco.Renderer:
        key = (width, height)
        if key not in self._renderers:
            renderer = mujoco.Renderer(self.model, height=height, width=width)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            self._renderers[key] = renderer
        return self._renderers[key]

    def close(self) -> None:
        """Free the renderers' GL contexts (the robot stays usable; they are remade on demand)."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    def __enter__(self) -> "SimRobot":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
