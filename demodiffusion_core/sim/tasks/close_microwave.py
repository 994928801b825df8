"""Close the microwave: push its open door shut.

The paper's task: "The task is to close the microwave located at the corner of the
table. The episode is considered successful if the handle part touches the body part
of the microwave at the end of the episode." Prompt: "close the microwave".

Simulated analogue. A microwave at the front-right corner of the workspace (the
robot's right is world -y), its front facing the robot: a static hollow body
(26 x 32 x 21 cm: floor, roof, back, left wall and a control-panel block on the
right, open at the front) and a door (21.5 x 20 x 1.8 cm, 600 g) with a handle bar
near its free (right) edge. The door hangs on a vertical hinge at the body's front
left edge, a real MuJoCo hinge joint with a little dry friction (0.05 N m) and
viscous damping (0.2 N m s / rad), so it stops soon after it is let go. It starts
open (85 degrees nominally; 90 degrees is square to the front). At angle 0 the
door's inner face lies on the body's front face, and what stops a closing door is
that contact: its handle side touches the body (the door is a child of the body, but
MuJoCo filters parent-child contacts only between bodies that are not welded to the
world, and the static body is). The joint's lower limit, 2 degrees further, is a
backstop. The robot can only close the door through finger contacts.

Success. The paper's "the handle part touches the body part" means the door is shut,
its handle side against the body. The check is geometric: the handle's base (where
it meets the door) is within 1 cm of the body's front face (`handle_gap`), i.e. the
door angle is below about asin(0.01 / 0.19 m) = 3.0 degrees (`closed_angle`). A
contact test would be the literal reading, but a door resting at its stop with
nothing pressing it touches at zero penetration, and MuJoCo reports such contacts or
not depending on round-off; and detecting them from a distance with a geom `margin`
made contact forces that pushed a shut door open by itself (4 degrees in 3 s). The
gap at the handle is the stable measure of the same state. A door left ajar by more
than a centimetre at the handle fails, a door pushed to its stop succeeds.

The door angle `beta` is 0 shut; in the microwave frame (x from the front toward
the back, y to the left as seen from the robot, z up) the door's direction from the
hinge to its free edge is e = (-sin beta, -cos beta, 0) and its outer face's normal
is o = (-cos beta, sin beta, 0).

Expert (privileged state): gripper closed, pointing down, hand above the door's top
edge, its long axis along the door. It comes down on the outside of the open door,
puts the fingers against the door's outer face 13 cm from the hinge (inside the
handle, which is 19 cm out), and sweeps them along the door's arc, pressing 4 mm
into the face, until the door is shut; then it backs away.

Placement convention: the microwave's `Placement.pos` is the centre of its footprint
at the table surface (z = 0: resting on the table top); yaw turns it about z (yaw 0:
front face toward -x, the robot). Layout parameter "door_angle": the door's initial
angle, radians.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Sequence

import mujoco
import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.distractors import sample_distractors
from demodiffusion_core.sim.scene import SceneAddition, SceneConfig
from demodiffusion_core.sim.task import Keyframe, Layout, Placement, Task, TaskEnv
from demodiffusion_core.sim.tasks.common import (
    check_rng,
    check_spread,
    hinge_sweep_plan,
    whole_distractor_count,
    yaw_matrix,
    yaw_quat,
)

MICROWAVE = "microwave"
DOOR = "microwave_door"
HINGE = "microwave_hinge"
HANDLE = "microwave_handle"
DOOR_ANGLE = "door_angle"
#: The success tolerance: the handle's base within this of the body's front face, m.
HANDLE_GAP = 0.01

#: Half-thickness of the closed Panda fingers along the TCP x axis (URDF collision boxes).
FINGER_HALF_X = 0.011


@dataclass(frozen=True)
class MicrowaveGeometry:
    """The microwave (metres, kilograms, newton metres).

    Attributes:
        body_size: (depth along x, width along y, height) of the body.
        wall: wall thickness.
        panel_width: width of the control-panel block on the right (-y) side.
        door_thickness: door thickness.
        door_mass: door mass (handle included).
        handle_inset: distance from the door's free edge to the handle's centre line.
        handle_size: (standoff from the door face, width, height) of the handle bar.
        hinge_friction: dry friction of the hinge (`frictionloss`), N m.
        hinge_damping: viscous damping of the hinge, N m s / rad.
        max_angle: upper limit of the hinge, radians.
        overtravel: the hinge's lower limit is -overtravel, radians: past shut, so
            that what stops a closing door is its contact with the body's front.
        shell_rgba, door_rgba: colours of the body shell and of the door (RGBA in [0, 1]).
        hinge_side: +1 hinges the door on the body's left (+y) edge with the panel on
            the right, as the paper's microwave; -1 mirrors the body and door left-right.
    """

    body_size: tuple[float, float, float] = (0.26, 0.32, 0.21)
    wall: float = 0.015
    panel_width: float = 0.105
    door_thickness: float = 0.018
    door_mass: float = 0.6
    handle_inset: float = 0.025
    handle_size: tuple[float, float, float] = (0.025, 0.016, 0.12)
    hinge_friction: float = 0.05
    hinge_damping: float = 0.2
    max_angle: float = float(np.radians(120.0))
    overtravel: float = float(np.radians(2.0))
    shell_rgba: tuple[float, float, float, float] = (0.85, 0.85, 0.82, 1.0)
    door_rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.78, 1.0)
    hinge_side: float = 1.0

    @property
    def door_width(self) -> float:
        """Door size from the hinge to its free edge."""
        return self.body_size[1] - self.panel_width

    @property
    def door_height(self) -> float:
        return self.body_size[2] - 0.01

    @property
    def hinge_local(self) -> np.ndarray:
        """(3,) the hinge axis at mid-height, microwave frame (origin: footprint centre)."""
        depth, width, height = self.body_size
        return np.array([-depth / 2 - self.door_thickness / 2, self.hinge_side * width / 2, height / 2])

    @property
    def handle_radius(self) -> float:
        """Distance from the hinge to the handle's centre line."""
        return self.door_width - self.handle_inset

    @property
    def closed_angle(self) -> float:
        """Door angle below which the handle's base is within `HANDLE_GAP` of the front, rad."""
        return float(np.arcsin(HANDLE_GAP / self.handle_radius))


def door_direction(beta: float, side: float = 1.0) -> np.ndarray:
    """(3,) unit direction from the hinge to the door's free edge, microwave frame
    (`side`: `MicrowaveGeometry.hinge_side`)."""
    return np.array([-np.sin(beta), -side * np.cos(beta), 0.0])


def door_outer_normal(beta: float, side: float = 1.0) -> np.ndarray:
    """(3,) unit normal of the door's outer face, microwave frame (`side` as above)."""
    return np.array([-np.cos(beta), side * np.sin(beta), 0.0])


class CloseMicrowave(Task):
    """Close the microwave: push its hinged door shut."""

    name: ClassVar[str] = "close_microwave"
    prompt: ClassVar[str] = "close the microwave"
    success_rule: ClassVar[str] = (
        "the microwave door is shut at the end of the episode: the handle's base is within 1 cm of the "
        "body's front face (door angle below 3.0 degrees)"
    )
    episode_seconds: ClassVar[float] = 12.0

    #: Nominal microwave: footprint centre at the front-right corner of the workspace.
    nominal_xy: ClassVar[tuple[float, float]] = (0.66, -0.40)
    nominal_yaw: ClassVar[float] = 0.0
    nominal_angle: ClassVar[float] = float(np.radians(85.0))
    #: Evaluation region at spread 1: +-5 cm, +-10 degrees yaw, door angle +-15 degrees.
    position_range: ClassVar[float] = 0.05
    yaw_range: ClassVar[float] = float(np.radians(10.0))
    angle_range: ClassVar[float] = float(np.radians(15.0))
    #: Where the footprint centre may go at any spread (reach of the door's arc).
    reachable_x: ClassVar[tuple[float, float]] = (0.55, 0.75)
    reachable_y: ClassVar[tuple[float, float]] = (-0.50, -0.25)
    #: Initial door angles allowed at any spread.
    angle_limits: ClassVar[tuple[float, float]] = (float(np.radians(30.0)), float(np.radians(105.0)))

    def __init__(self, geometry: MicrowaveGeometry | None = None) -> None:
        self.geometry = geometry or MicrowaveGeometry()

    # ------------------------------------------------------------------ layouts

    def nominal_layout(self) -> Layout:
        x, y = self.nominal_xy
        return Layout((Placement(MICROWAVE, (x, y, 0.0), self.nominal_yaw),), params=((DOOR_ANGLE, self.nominal_angle),))

    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        check_rng(rng)
        check_spread(spread)
        count = whole_distractor_count(distractors)
        xy = np.asarray(self.nominal_xy) + rng.uniform(-1.0, 1.0, 2) * self.position_range * spread
        xy = np.clip(xy, [self.reachable_x[0], self.reachable_y[0]], [self.reachable_x[1], self.reachable_y[1]])
        yaw = float(self.nominal_yaw + rng.uniform(-1.0, 1.0) * self.yaw_range * spread)
        angle = float(np.clip(self.nominal_angle + rng.uniform(-1.0, 1.0) * self.angle_range * spread, *self.angle_limits))
        microwave = Placement(MICROWAVE, (float(xy[0]), float(xy[1]), 0.0), yaw)
        keep_clear = self._keep_clear(microwave, angle)
        return Layout((microwave,), sample_distractors(rng, count, keep_clear), ((DOOR_ANGLE, angle),))

    def _keep_clear(self, microwave: Placement, angle: float) -> list[tuple[float, float]]:
        """(x, y) points distractors keep 15 cm from: the body, the door's swing, the approach."""
        g = self.geometry
        side = g.hinge_side
        hinge = g.hinge_local[:2]
        local = [np.zeros(2), np.array([0.0, 0.1]), np.array([0.0, -0.1]), hinge]
        for beta in (angle, angle / 2):
            for s in (0.1, 0.2):
                local.append(hinge + s * door_direction(beta, side)[:2])
        local.append(hinge + 0.13 * door_direction(angle, side)[:2] + 0.06 * door_outer_normal(angle, side)[:2])
        rot = yaw_matrix(microwave.yaw)[:2, :2]
        return [tuple(np.asarray(microwave.pos[:2]) + rot @ p) for p in local]

    # ------------------------------------------------------------------ scene

    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        microwave = layout.placement(MICROWAVE)
        angle = layout.param(DOOR_ANGLE, self.nominal_angle)
        g = self.geometry
        if not 0.0 <= angle <= g.max_angle:
            raise ValidationError(f"{DOOR_ANGLE}: {angle} rad, expected within [0, {g.max_angle:.3f}]")

        def add(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            depth, width, height = g.body_size
            t = g.wall
            side = g.hinge_side
            pos = [microwave.pos[0], microwave.pos[1], config.table.top_z + microwave.pos[2]]
            body = spec.worldbody.add_body(name=MICROWAVE, pos=pos, quat=list(yaw_quat(microwave.yaw)))
            shell = list(g.shell_rgba)
            box = mujoco.mjtGeom.mjGEOM_BOX
            inner_h = height / 2 - t
            body.add_geom(name=f"{MICROWAVE}_floor", type=box, size=[depth / 2, width / 2, t / 2], pos=[0, 0, t / 2], rgba=shell)
            body.add_geom(name=f"{MICROWAVE}_roof", type=box, size=[depth / 2, width / 2, t / 2], pos=[0, 0, height - t / 2], rgba=shell)
            back_half = (width - t - g.panel_width) / 2  # between the left wall and the panel
            back_y = side * (width / 2 - t - back_half)
            body.add_geom(name=f"{MICROWAVE}_back", type=box, size=[t / 2, back_half, inner_h], pos=[depth / 2 - t / 2, back_y, height / 2], rgba=shell)
            body.add_geom(name=f"{MICROWAVE}_left", type=box, size=[depth / 2, t / 2, inner_h], pos=[0, side * (width / 2 - t / 2), height / 2], rgba=shell)
            panel_y = side * (-width / 2 + g.panel_width / 2)
            body.add_geom(name=f"{MICROWAVE}_panel", type=box, size=[depth / 2, g.panel_width / 2, inner_h], pos=[0, panel_y, height / 2], rgba=[0.3, 0.3, 0.32, 1.0])
            body.add_geom(  # keypad, visual only
                type=box, size=[0.001, g.panel_width * 0.35, inner_h * 0.6], pos=[-depth / 2 - 0.001, panel_y, height / 2],
                rgba=[0.1, 0.1, 0.1, 1.0], contype=0, conaffinity=0,
            )
            # The door body is built at its initial angle, and the joint's `ref` says so:
            # qpos0 (what a reset restores) is that angle and qpos 0 is shut.
            door = body.add_body(
                name=DOOR, pos=list(g.hinge_local), quat=[float(np.cos(angle / 2)), 0.0, 0.0, float(-side * np.sin(angle / 2))],
            )
            door.add_joint(
                name=HINGE, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 0.0, -side],
                range=[-g.overtravel, g.max_angle], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                damping=g.hinge_damping, frictionloss=g.hinge_friction, armature=0.005, ref=angle,
            )
            wd, hd, td = g.door_width, g.door_height, g.door_thickness
            door.add_geom(
                name=f"{DOOR}_geom", type=box, size=[td / 2, wd / 2, hd / 2], pos=[0, -side * wd / 2, 0],
                mass=g.door_mass * 0.9, rgba=list(g.door_rgba), friction=[0.8, 0.01, 0.0001],
            )
            door.add_geom(  # window, visual only
                type=box, size=[0.001, wd * 0.3, hd * 0.32], pos=[-td / 2 - 0.001, -side * wd * 0.45, 0],
                rgba=[0.1, 0.12, 0.15, 1.0], contype=0, conaffinity=0,
            )
            standoff, hw, hh = g.handle_size
            door.add_geom(
                name=HANDLE, type=box, size=[standoff / 2, hw / 2, hh / 2],
                pos=[-td / 2 - standoff / 2, -side * g.handle_radius, 0], mass=g.door_mass * 0.1,
                rgba=[0.2, 0.2, 0.2, 1.0],
            )

        return [add]

    # ------------------------------------------------------------------ state

    def door_angle(self, env: TaskEnv) -> float:
        """The door's hinge angle, radians (0 shut)."""
        return env.joint_position(HINGE)

    def microwave_frame(self, env: TaskEnv) -> np.ndarray:
        """(4, 4) world pose of the microwave frame (footprint centre, x toward its back)."""
        return env.body_pose(MICROWAVE)

    def handle_position(self, env: TaskEnv) -> np.ndarray:
        """(3,) world position of the handle bar's centre."""
        return np.array(env.data.geom_xpos[env.model.geom(HANDLE).id])

    def object_state(self, env: TaskEnv) -> np.ndarray:
        """Handle centre (3), door orientation quat_wxyz (4), body position (3), door angle (1)."""
        body = self.microwave_frame(env)[:3, 3]
        return np.concatenate([self.handle_position(env), env.body_quat_wxyz(DOOR), body, [self.door_angle(env)]])

    def handle_gap(self, env: TaskEnv) -> float:
        """Distance (m) from the door's inner face, on the handle's centre line, to the
        body's front face: 0 when the handle side touches the body, negative if pressed in."""
        g = self.geometry
        door = env.body_pose(DOOR)
        point = door[:3, :3] @ np.array([g.door_thickness / 2, -g.hinge_side * g.handle_radius, 0.0]) + door[:3, 3]
        frame = self.microwave_frame(env)
        local = frame[:3, :3].T @ (point - frame[:3, 3])
        return float(-g.body_size[0] / 2 - local[0])

    def is_success(self, env: TaskEnv) -> bool:
        return bool(self.handle_gap(env) < HANDLE_GAP)

    # ------------------------------------------------------------------ expert

    #: Expert parameters: where the fingers push, as a fraction of the door width
    #: from the hinge; how far into the door face they are commanded (m); the
    #: clearance outside the door on the way down (m); the TCP height below the
    #: door's top edge (m; the hand, 5.8 cm above the TCP, then clears the door); the
    #: approach height above the working height (m); the sweep speed (rad/s).
    push_fraction: ClassVar[float] = 0.6
    press_depth: ClassVar[float] = 0.004
    approach_gap: ClassVar[float] = 0.03
    below_top: ClassVar[float] = 0.035
    approach_height: ClassVar[float] = 0.08
    sweep_speed: ClassVar[float] = float(np.radians(30.0))

    def contact_tcp(self, frame: np.ndarray, beta: float, gap: float) -> np.ndarray:
        """(4, 4) TCP pose with the fingers' face `gap` metres outside the door's outer
        face (negative: pressing into it) at door angle `beta`; pointing down, the
        TCP x axis along the push direction."""
        g = self.geometry
        outer = door_outer_normal(beta, g.hinge_side)
        radius = self.push_fraction * g.door_width
        offset = g.door_thickness / 2 + FINGER_HALF_X + gap
        local = g.hinge_local + radius * door_direction(beta, g.hinge_side) + offset * outer
        local[2] = g.hinge_local[2] + g.door_height / 2 - self.below_top
        rot = frame[:3, :3]
        x = rot @ -outer
        z = np.array([0.0, 0.0, -1.0])
        pose = np.eye(4)
        pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        pose[:3, 3] = rot @ local + frame[:3, 3]
        return pose

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        frame = self.microwave_frame(env)
        end_angle = float(np.radians(-1.0))
        plan = hinge_sweep_plan(
            lambda beta, gap: self.contact_tcp(frame, beta, gap), self.door_angle(env), end_angle,
            approach_gap=self.approach_gap, approach_height=self.approach_height,
            press_depth=self.press_depth, sweep_speed=self.sweep_speed,
        )
        plan.append(Keyframe(plan[-1].tcp_pose, 1.0, 0.5))
        back = plan[-1].tcp_pose.copy()
        back[:3, 3] += 0.06 * (frame[:3, :3] @ door_outer_normal(0.0, self.geometry.hinge_side)) + np.array([0.0, 0.0, 0.04])
        plan.append(Keyframe(back, 1.0, 1.2))
        return plan
