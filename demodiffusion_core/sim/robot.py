"""`SimRobot`: the simulated Panda behind the DROID action interface.

One action (8,) = 7 joint velocities (rad/s) + gripper closing in [0, 1] (1 = closed),
held for one control period (1/15 s by default). Each `step`:

1. validates the action: shape (8,), finite, gripper in [0, 1] (else `ValidationError`,
   a `ValueError`);
2. clips each joint velocity to the URDF velocity limit (`PandaModel().limits`), and
   near a joint limit caps the speed toward it at `limit_approach_rate` times the
   distance left, so the joint slows down smoothly instead of hitting the limit at
   full speed and overshooting it;
3. keeps the TCP in the workspace box: the TCP position after one period, predicted
   from the current position target with the TCP Jacobian (pinocchio, same URDF:
   p + J v / rate), is clipped to the box, and the joint velocities are corrected
   to match: the correction is the damped least-squares solution with zero angular
   change, so only the outward part of the TCP motion is removed, and motion along
   the wall and rotation continue. If the correction pushed a joint over its
   velocity limit, the whole command is scaled down uniformly (not clipped per
   joint, which could point it outward again). A TCP already outside the box on
   some axis (after a reset, or by the linear prediction's small error on curved
   paths) is brought back on that axis at `workspace_return_speed`, whatever the
   command;
4. integrates the velocity into the joint position target over the period:
   target += v / rate, clipped to the joint limits minus `joint_limit_margin`. The
   target integrates from the previous target, not from the measured position, so
   commanded displacements add up exactly; before each step it is pulled back to
   within `max_target_lead` of the measured position (anti-windup: an arm blocked by
   contact does not accumulate an ever-growing target and force);
5. runs the physics substeps, ramping the target linearly over the period and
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
from demodiffusion_core.sim.scene import ARM_ACTUATORS, FINGER_ACTUATORS, TCP_SITE  # noqa: E402
from demodiffusion_core.types import ACTION_DIM, NUM_ARM_JOINTS  # noqa: E402

_ACTION_LAYOUT = "7 joint velocities (rad/s) then the gripper closing in [0, 1]"


@dataclass(frozen=True)
class WorkspaceBox:
    """Axis-aligned box (world frame, metres) the TCP must stay in.

    The default leaves 15 cm around the base and keeps the TCP 1 cm above the
    default table top (z = 0), where the fingertips (9.5 mm beyond the TCP) just
    clear it when the gripper points down.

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


@dataclass(frozen=True)
class SimRobotConfig:
    """How `SimRobot` turns DROID actions into physics.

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
    """

    control_hz: float = 15.0
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    joint_limit_margin: float = 0.01
    max_target_lead: float = 0.05
    workspace_damping: float = 0.01
    workspace_return_speed: float = 0.05
    limit_approach_rate: float = 5.0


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


def _finger_velocity_limit() -> float:
    """The URDF's finger joint speed limit, m/s (the reduced PandaModel drops fingers)."""
    full = pin.buildModelFromUrdf(str(panda_urdf_path()))
    return float(full.velocityLimit[full.joints[full.getJointId(FINGER_JOINTS[0])].idx_v])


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
        """
        q = as_array("q", HOME_Q if q is None else q, (NUM_ARM_JOINTS,))
        if not self.limits.contains(q):
            bad = int(np.flatnonzero((q < self.limits.lower) | (q > self.limits.upper))[0])
            raise ValidationError(
                f"q: {ARM_JOINTS[bad]} = {q[bad]:.4f} rad, expected within "
                f"[{self.limits.lower[bad]}, {self.limits.upper[bad]}]"
            )
        if not 0.0 <= gripper_opening <= 1.0:
            raise ValidationError(f"gripper_opening: {gripper_opening}, expected a value in [0, 1]")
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
        """Apply one DROID action for one control period (see the module docstring).

        Args:
            action: (8,) 7 joint velocities in rad/s, then the gripper closing in
                [0, 1] (1 = closed).

        Returns:
            (8,) the action as applied: velocities after the velocity limits, the
            workspace box and the joint limits (the target's actual change over the
            period divided by the period), and the gripper closing.
        """
        a = validate_action(action)
        start = self._anti_windup(self._arm_target)
        velocity = np.clip(a[:NUM_ARM_JOINTS], -self.limits.velocity, self.limits.velocity)
        velocity = self._limit_to_workspace(start, self._brake_near_limits(start, velocity))
        end = self.limits.clip(start + velocity * self.control_period, margin=self.config.joint_limit_margin)
        end = self._stop_at_workspace(start, end)
        applied = (end - start) / self.control_period
        finger_goal = (1.0 - a[NUM_ARM_JOINTS]) * self._finger_open
        self._run_substeps(start, end, applied, finger_goal)
        self._arm_target = end
        mujoco.mj_forward(self.model, self.data)
        return np.append(applied, a[NUM_ARM_JOINTS])

    def _brake_near_limits(self, target: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Cap the speed (7,) rad/s toward each joint limit at rate * distance left."""
        margin, rate = self.config.joint_limit_margin, self.config.limit_approach_rate
        room_up = np.maximum(self.limits.upper - margin - target, 0.0)
        room_down = np.maximum(target - (self.limits.lower + margin), 0.0)
        return np.clip(velocity, -rate * room_down, rate * room_up)

    def _limit_to_workspace(self, target: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Remove the part of `velocity` (7,) rad/s that would take the TCP out of the box.

        The prediction starts from the TCP at the position target (7,) rad, which the
        arm is converging to, so the servo's lag does not let the TCP overshoot.
        """
        box, period = self.config.workspace, self.control_period
        placement, jac_local = self._kinematics.tcp_placement_and_jacobian(target)
        rot, p = placement.rotation, placement.translation
        predicted = p + rot @ (jac_local[:3] @ velocity) * period
        back = self.config.workspace_return_speed * period
        lower = np.minimum(box.lower, p + back)  # outside already: come back, at most `back`
        upper = np.maximum(box.upper, p - back)
        allowed = np.clip(predicted, lower, upper)
        if np.allclose(allowed, predicted, rtol=0.0, atol=1e-12):
            return velocity
        twist = np.concatenate([rot.T @ (allowed - predicted) / period, np.zeros(3)])  # TCP frame
        damping = self.config.workspace_damping ** 2 * np.eye(6)
        corrected = velocity + jac_local.T @ np.linalg.solve(jac_local @ jac_local.T + damping, twist)
        ratio = np.max(np.abs(corrected) / self.limits.velocity)
        return corrected / max(ratio, 1.0)

    def _workspace_violation(self, q: np.ndarray) -> float:
        """How far (m) the TCP at joints q lies outside the workspace box (0 inside)."""
        box = self.config.workspace
        p = self._kinematics.fk(q)[:3, 3]
        return float(np.max(np.maximum(np.maximum(np.asarray(box.lower) - p, p - np.asarray(box.upper)), 0.0)))

    def _stop_at_workspace(self, start: np.ndarray, end: np.ndarray, tolerance: float = 0.002) -> np.ndarray:
        """Safety net behind the linear correction of `_limit_to_workspace`: if the target
        `end` (7,) would still put the TCP more than `tolerance` m outside the box, and
        farther out than `start` is, shorten the step (bisection on the exact FK) so the
        TCP stops at the boundary. Saturated commands (every joint at its velocity limit)
        can defeat the one-step linear prediction; this cannot be defeated."""
        limit = max(self._workspace_violation(start), tolerance)
        if self._workspace_violation(end) <= limit:
            return end
        lo, hi = 0.0, 1.0
        for _ in range(12):
            mid = (lo + hi) / 2
            if self._workspace_violation(start + mid * (end - start)) <= limit:
                lo = mid
            else:
                hi = mid
        return start + lo * (end - start)

    def _anti_windup(self, target: np.ndarray) -> np.ndarray:
        """The previous target (7,) rad, pulled to within `max_target_lead` of the measured q."""
        q_now = self.data.qpos[self._arm_qpos]
        lead = self.config.max_target_lead
        return np.clip(target, q_now - lead, q_now + lead)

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
