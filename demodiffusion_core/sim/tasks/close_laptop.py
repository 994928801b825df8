"""Close the laptop: push an open laptop lid down onto its base.

The paper's task ("Shut Down the Laptop"): "The task is to close the laptop located in
front of the robot. The episode is considered successful if the angle of the laptop
is smaller than 10 degrees at the end of the episode." Prompt: "close the laptop".

Simulated analogue. A laptop in front of the robot, its screen facing the robot: a
static base slab (30 x 20 x 1.8 cm) and a lid (30 x 19 x 0.7 cm, 300 g) on a hinge
along the base's far top edge. The hinge is a real MuJoCo hinge joint with dry
friction (`frictionloss` 0.6 N m, more than the lid's largest gravity torque, about
0.28 N m, so the lid stays wherever it is pushed, like a real laptop hinge) and
viscous damping. The lid starts open, leaning back past vertical (105 degrees
nominally). At angle 0 the lid lies on the base's top face, and what stops it there
is that contact (the lid is a child of the base, but MuJoCo filters parent-child
contacts only between bodies that are not welded to the world, and the static base
is), with the joint's lower limit 2 degrees further as a backstop. The robot can only
close the lid through finger contacts.

The lid angle `theta` is 0 closed, pi/2 upright; the lid's direction from the hinge
(in the laptop frame: x away from the robot, y along the hinge, z up) is
d = (-cos theta, 0, sin theta), and the outward normal of its back (the face away
from the screen) is n = (sin theta, 0, cos theta).

Expert (privileged state): gripper closed, pointing down, the hand's long axis along
the hinge. It comes down behind the lid, puts the back corner of its fingertips
2 cm below the lid's top edge, and sweeps them along the lid's arc, pressing 4 mm into
the back face, from the lid's current angle down to closed; then it lifts away.

Placement convention: the laptop's `Placement.pos` is the centre of the base's
footprint at the table surface (z = 0: resting on the table top); yaw turns it about
z (yaw 0: the hinge along the world y axis, behind the base as seen from the robot).
Layout parameter "lid_angle": the lid's initial angle, radians.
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

LAPTOP = "laptop"
LID = "laptop_lid"
HINGE = "laptop_hinge"
LID_ANGLE = "lid_angle"
#: Success: lid angle below this at the end of the episode (the paper's 10 degrees).
CLOSED_ANGLE = float(np.radians(10.0))

#: Finger geometry in the TCP frame (from the Panda URDF's finger collision boxes):
#: half-thickness of the closed fingers along the TCP x axis, and how far the
#: fingertips reach beyond the TCP along its z (approach) axis.
FINGER_HALF_X = 0.011
FINGERTIP_Z = 0.0095


@dataclass(frozen=True)
class LaptopGeometry:
    """The laptop (metres, kilograms, newton metres).

    Attributes:
        base_size: (depth along x, width along y, height) of the base slab.
        lid_length: lid size from the hinge to its top edge.
        lid_thickness: lid thickness.
        lid_mass: lid mass.
        hinge_friction: dry friction of the hinge (`frictionloss`), N m.
        hinge_damping: viscous damping of the hinge, N m s / rad.
        max_angle: upper limit of the hinge, radians.
        overtravel: the hinge's lower limit is -overtravel, radians: past closed, so
            that what stops a closing lid is its contact with the base.
        friction_solimp: (dmin, dmax) impedance of the hinge's dry-friction
            constraint. MuJoCo's default (0.9, 0.95) lets a lid under its gravity
            torque creep at about 1 degree per second; at 0.999 it creeps about
            0.02 degree per second, so an idle lid stays put for an episode.
        base_rgba, lid_rgba: colours of the base and of the lid (RGBA in [0, 1]).
    """

    base_size: tuple[float, float, float] = (0.20, 0.30, 0.018)
    lid_length: float = 0.19
    lid_thickness: float = 0.007
    lid_mass: float = 0.30
    hinge_friction: float = 0.6
    hinge_damping: float = 0.05
    max_angle: float = float(np.radians(130.0))
    overtravel: float = float(np.radians(2.0))
    friction_solimp: tuple[float, float] = (0.999, 0.999)
    base_rgba: tuple[float, float, float, float] = (0.25, 0.25, 0.28, 1.0)
    lid_rgba: tuple[float, float, float, float] = (0.55, 0.56, 0.6, 1.0)

    @property
    def hinge_local(self) -> np.ndarray:
        """(3,) the hinge line's centre in the laptop frame (origin: base footprint centre)."""
        depth, _, height = self.base_size
        return np.array([depth / 2, 0.0, height + self.lid_thickness / 2])


def lid_direction(theta: float) -> np.ndarray:
    """(3,) unit direction from the hinge to the lid's top edge, laptop frame."""
    return np.array([-np.cos(theta), 0.0, np.sin(theta)])


def lid_back_normal(theta: float) -> np.ndarray:
    """(3,) outward unit normal of the lid's back (away from the screen), laptop frame."""
    return np.array([np.sin(theta), 0.0, np.cos(theta)])


class CloseLaptop(Task):
    """Close the laptop: push its hinged lid down below 10 degrees."""

    name: ClassVar[str] = "close_laptop"
    prompt: ClassVar[str] = "close the laptop"
    success_rule: ClassVar[str] = "the laptop lid's hinge angle is below 10 degrees at the end of the episode"
    episode_seconds: ClassVar[float] = 14.0

    #: Nominal laptop: base centre 52 cm in front of the robot, hinge at x = 0.62 m.
    nominal_xy: ClassVar[tuple[float, float]] = (0.52, 0.0)
    nominal_angle: ClassVar[float] = float(np.radians(105.0))
    #: Nominal yaw of the laptop frame, radians (0: facing the robot).
    nominal_yaw: ClassVar[float] = 0.0
    #: Evaluation region at spread 1: +-5 cm, +-10 degrees yaw, lid angle +-5 degrees.
    position_range: ClassVar[float] = 0.05
    yaw_range: ClassVar[float] = float(np.radians(10.0))
    angle_range: ClassVar[float] = float(np.radians(5.0))
    #: Where the base centre may go at any spread (the arm reaches about 0.78 m with
    #: its gripper pointing down, and the lid's top edge is 10 cm beyond the base centre).
    reachable_x: ClassVar[tuple[float, float]] = (0.40, 0.58)
    reachable_y: ClassVar[tuple[float, float]] = (-0.25, 0.25)
    #: Initial lid angles allowed at any spread.
    angle_limits: ClassVar[tuple[float, float]] = (float(np.radians(60.0)), float(np.radians(115.0)))

    def __init__(self, geometry: LaptopGeometry | None = None) -> None:
        self.geometry = geometry or LaptopGeometry()

    # ------------------------------------------------------------------ layouts

    def nominal_layout(self) -> Layout:
        x, y = self.nominal_xy
        return Layout((Placement(LAPTOP, (x, y, 0.0), self.nominal_yaw),), params=((LID_ANGLE, self.nominal_angle),))

    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        check_rng(rng)
        check_spread(spread)
        count = whole_distractor_count(distractors)
        xy = np.asarray(self.nominal_xy) + rng.uniform(-1.0, 1.0, 2) * self.position_range * spread
        xy = np.clip(xy, [self.reachable_x[0], self.reachable_y[0]], [self.reachable_x[1], self.reachable_y[1]])
        yaw = float(self.nominal_yaw + rng.uniform(-1.0, 1.0) * self.yaw_range * spread)
        angle = float(np.clip(self.nominal_angle + rng.uniform(-1.0, 1.0) * self.angle_range * spread, *self.angle_limits))
        laptop = Placement(LAPTOP, (float(xy[0]), float(xy[1]), 0.0), yaw)
        return Layout((laptop,), sample_distractors(rng, count, self._keep_clear(laptop)), ((LID_ANGLE, angle),))

    def _keep_clear(self, laptop: Placement) -> list[tuple[float, float]]:
        """(x, y) points distractors keep 15 cm from: the base, the lid's sweep, the approach."""
        rot = yaw_matrix(laptop.yaw)[:2, :2]
        local = [(0.0, 0.0), (0.0, 0.10), (0.0, -0.10), (0.12, 0.0), (0.12, 0.10), (0.12, -0.10), (-0.14, 0.0)]
        return [tuple(np.asarray(laptop.pos[:2]) + rot @ np.asarray(p)) for p in local]

    # ------------------------------------------------------------------ scene

    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        laptop = layout.placement(LAPTOP)
        angle = layout.param(LID_ANGLE, self.nominal_angle)
        g = self.geometry
        if not 0.0 <= angle <= g.max_angle:
            raise ValidationError(f"{LID_ANGLE}: {angle} rad, expected within [0, {g.max_angle:.3f}]")

        def add(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            depth, width, height = g.base_size
            pos = [laptop.pos[0], laptop.pos[1], config.table.top_z + laptop.pos[2]]
            base = spec.worldbody.add_body(name=LAPTOP, pos=pos, quat=list(yaw_quat(laptop.yaw)))
            base.add_geom(
                name=f"{LAPTOP}_base", type=mujoco.mjtGeom.mjGEOM_BOX, size=[depth / 2, width / 2, height / 2],
                pos=[0.0, 0.0, height / 2], rgba=list(g.base_rgba),
            )
            base.add_geom(  # keyboard inset, visual only
                type=mujoco.mjtGeom.mjGEOM_BOX, size=[depth * 0.3, width * 0.4, 0.0005],
                pos=[-depth * 0.05, 0.0, height], rgba=[0.1, 0.1, 0.1, 1.0], contype=0, conaffinity=0,
            )
            # The lid body is built at its initial angle, and the joint's `ref` says
            # so: qpos0 (what a reset restores) is that angle and qpos 0 is closed.
            lid = base.add_body(
                name=LID, pos=list(g.hinge_local),
                quat=[float(np.cos(angle / 2)), 0.0, float(np.sin(angle / 2)), 0.0],
            )
            lid.add_joint(
                name=HINGE, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 1.0, 0.0],
                range=[-g.overtravel, g.max_angle], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                damping=g.hinge_damping, frictionloss=g.hinge_friction, armature=0.002, ref=angle,
                solimp_friction=[*g.friction_solimp, 0.001, 0.5, 2.0],
            )
            lid.add_geom(
                name=f"{LID}_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[g.lid_length / 2, width / 2, g.lid_thickness / 2], pos=[-g.lid_length / 2, 0.0, 0.0],
                mass=g.lid_mass, rgba=list(g.lid_rgba), friction=[0.8, 0.01, 0.0001],
            )
            lid.add_geom(  # screen, on the face that closes onto the keyboard; visual only
                type=mujoco.mjtGeom.mjGEOM_BOX, size=[g.lid_length * 0.42, width * 0.44, 0.0005],
                pos=[-g.lid_length / 2, 0.0, -g.lid_thickness / 2], rgba=[0.1, 0.2, 0.35, 1.0],
                contype=0, conaffinity=0,
            )

        return [add]

    # ------------------------------------------------------------------ state

    def lid_angle(self, env: TaskEnv) -> float:
        """The lid's hinge angle, radians (0 closed)."""
        return env.joint_position(HINGE)

    def laptop_frame(self, env: TaskEnv) -> np.ndarray:
        """(4, 4) world pose of the laptop frame (base footprint centre, x away from the robot)."""
        return env.body_pose(LAPTOP)

    def lid_edge_point(self, env: TaskEnv) -> np.ndarray:
        """(3,) world position of the centre of the lid's top (free) edge."""
        lid = env.body_pose(LID)
        return lid[:3, :3] @ np.array([-self.geometry.lid_length, 0.0, 0.0]) + lid[:3, 3]

    def object_state(self, env: TaskEnv) -> np.ndarray:
        """Lid top-edge centre (3), lid orientation quat_wxyz (4), base position (3), lid angle (1)."""
        base = self.laptop_frame(env)[:3, 3]
        return np.concatenate([self.lid_edge_point(env), env.body_quat_wxyz(LID), base, [self.lid_angle(env)]])

    def is_success(self, env: TaskEnv) -> bool:
        return bool(self.lid_angle(env) < CLOSED_ANGLE)

    # ------------------------------------------------------------------ expert

    #: Expert parameters: how far below the top edge the fingertips push (m), how
    #: far into the lid's back face they are commanded (m), the clearance behind the
    #: lid on the way down (m), the height of the approach above the contact (m), and
    #: the sweep speed (rad/s).
    push_below_edge: ClassVar[float] = 0.02
    press_depth: ClassVar[float] = 0.004
    approach_gap: ClassVar[float] = 0.03
    approach_height: ClassVar[float] = 0.08
    sweep_speed: ClassVar[float] = float(np.radians(25.0))

    def tool_rotation(self, frame: np.ndarray) -> np.ndarray:
        """(3, 3) expert TCP orientation: pointing down, fingers closing along the hinge."""
        x = frame[:3, 0]
        return np.column_stack([x, -frame[:3, 1], [0.0, 0.0, -1.0]])

    def contact_tcp(self, frame: np.ndarray, theta: float, gap: float) -> np.ndarray:
        """(4, 4) TCP pose that puts the fingertips' back corner `gap` metres behind the
        lid's back face (negative: pressing into it) at lid angle `theta`."""
        g = self.geometry
        radius = g.lid_length - self.push_below_edge
        corner_local = g.hinge_local + radius * lid_direction(theta) + (g.lid_thickness / 2 + gap) * lid_back_normal(theta)
        rot = self.tool_rotation(frame)
        corner = frame[:3, :3] @ corner_local + frame[:3, 3]
        pose = np.eye(4)
        pose[:3, :3] = rot
        pose[:3, 3] = corner - rot @ np.array([-FINGER_HALF_X, 0.0, FINGERTIP_Z])
        return pose

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        frame = self.laptop_frame(env)
        end_angle = float(np.radians(1.0))
        plan = hinge_sweep_plan(
            lambda theta, gap: self.contact_tcp(frame, theta, gap), self.lid_angle(env), end_angle,
            approach_gap=self.approach_gap, approach_height=self.approach_height,
            press_depth=self.press_depth, sweep_speed=self.sweep_speed,
        )
        plan.append(Keyframe(self.contact_tcp(frame, end_angle, -self.press_depth), 1.0, 0.5))
        lift = plan[-1].tcp_pose.copy()
        lift[2, 3] += 0.10
        lift[:3, 3] -= 0.05 * frame[:3, 0]
        plan.append(Keyframe(lift, 1.0, 1.2))
        return plan
