"""Pick up the bear doll.

The paper's task: "pick up the teddy bear located at the center of the table. The
human demonstration grasps the neck of the bear and picks it up. The episode is
considered successful if the robot picks up the bear by the end of the episode."
Prompt: "pick up the bear doll".

Simulated analogue. The bear sits on the table facing the robot: one rigid free body
of primitives, 16 cm tall, 175 g. A cylinder torso (6.4 cm across) with two capsule
legs stretched out in front and two arms hanging at its sides, a 4 cm thick neck,
and a head made of a capsule lying left-right (4.4 cm deep, 6.8 cm wide) with two
spherical ears on top; snout and eyes are drawn but do not collide. The expert
reaches the neck from the front with the gripper level (approach axis horizontal,
fingers closing left-right) and pinches it, then lifts the bear 20 cm. A top-down
pinch does not fit: the hand's collision hull starts 3.7 cm above the TCP, so a head
above the neck would hit it. Level, the fingers are only 2.2 cm tall, so they fit
between the torso top and the head with 7 mm to spare on each side, and the hand
stays in front of the bear (the torso and head reach 3.2 and 2.2 cm forward of the
neck's axis, the hand's hull starts 3.7 cm behind the TCP; the legs are below it).
The head is wider than the neck, so it would also keep the bear from sliding down
out of a loose pinch. Nothing is welded: the bear moves only through finger contacts.

Placement convention: `Placement.pos` is the bear's body origin relative to the
table top (z = 0: sitting on the table): the centre of the torso's bottom face. The
bear faces its body +x; yaw turns it about z (yaw pi: facing the robot).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Sequence

import mujoco
import numpy as np

from demodiffusion_core.sim.distractors import sample_distractors
from demodiffusion_core.sim.scene import SceneAddition, SceneConfig
from demodiffusion_core.sim.task import Keyframe, Layout, Placement, Task, TaskEnv
from demodiffusion_core.sim.tasks.common import (
    body_yaw,
    check_layout_objects,
    check_sampling_args,
    placement_position,
    rigid_object_state,
    yaw_quat,
)

BEAR = "bear"
OBJECTS = (BEAR,)


@dataclass(frozen=True)
class BearGeometry:
    """The bear doll (metres, kilograms); body frame: origin at the torso's bottom
    centre, +x the bear's front, +y its left, z up.

    Attributes:
        torso_radius, torso_height: the sitting torso (a cylinder).
        neck_radius: the neck the fingers pinch (a vertical capsule).
        neck_length: visible neck between the torso top and the head's bottom.
        head_radius: the head capsule's radius (its depth front-to-back is twice this).
        head_half_width: half-length of the head capsule's axis (left-right).
        masses: mass of (torso, each leg, each arm, neck, head, each ear).
        friction: (sliding, torsional, rolling) of the plush.
    """

    torso_radius: float = 0.032
    torso_height: float = 0.07
    neck_radius: float = 0.02
    neck_length: float = 0.036
    head_radius: float = 0.022
    head_half_width: float = 0.012
    masses: tuple[float, float, float, float, float, float] = (0.09, 0.01, 0.008, 0.01, 0.035, 0.002)
    friction: tuple[float, float, float] = (1.0, 0.01, 0.0001)

    @property
    def neck_z(self) -> float:
        """Height of the neck's middle above the bear's bottom: where the fingers pinch."""
        return self.torso_height + self.neck_length / 2

    @property
    def head_z(self) -> float:
        return self.torso_height + self.neck_length + self.head_radius

    @property
    def mass(self) -> float:
        torso, leg, arm, neck, head, ear = self.masses
        return torso + 2 * leg + 2 * arm + neck + head + 2 * ear


class PickBear(Task):
    """Pick the bear doll up by its neck and hold it in the air.

    Class attributes (metres, radians, seconds):
        nominal_xy: the bear's position in the demo scene (the table centre, in
            front of the robot).
        nominal_yaw: its heading in the demo scene (pi: facing the robot).
        region_half: half-size of the placement square at spread 1 (like the paper's
            taped area).
        yaw_half: half-range of the yaw about nominal at spread 1.
        lift: how far the expert raises the bear.
        standoff: the expert lines up this far in front of the neck before moving in.
        success_height: the bear's lowest point must end at least this far above the
            table top.
    """

    name: ClassVar[str] = "pick_bear"
    prompt: ClassVar[str] = "pick up the bear doll"
    success_rule: ClassVar[str] = "at the end the bear's lowest point is at least 5 cm above the table top"
    episode_seconds: ClassVar[float] = 10.0

    geometry: ClassVar[BearGeometry] = BearGeometry()
    nominal_xy: ClassVar[tuple[float, float]] = (0.50, 0.0)
    nominal_yaw: ClassVar[float] = np.pi
    region_half: ClassVar[float] = 0.05
    yaw_half: ClassVar[float] = 0.5
    lift: ClassVar[float] = 0.20
    standoff: ClassVar[float] = 0.13
    success_height: ClassVar[float] = 0.05

    # ------------------------------------------------------------------ layout

    def nominal_layout(self) -> Layout:
        return Layout((Placement(BEAR, (*self.nominal_xy, 0.0), self.nominal_yaw),))

    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        """The bear within +-5 cm and +-0.5 rad of nominal (at spread 1)."""
        check_sampling_args(spread, distractors)
        xy = np.asarray(self.nominal_xy) + rng.uniform(-1, 1, 2) * self.region_half * spread
        yaw = float(self.nominal_yaw + rng.uniform(-1, 1) * self.yaw_half * spread)
        bear = Placement(BEAR, (float(xy[0]), float(xy[1]), 0.0), yaw)
        return Layout((bear,), sample_distractors(rng, distractors, self._keep_clear(xy, yaw)))

    def _keep_clear(self, xy: np.ndarray, yaw: float) -> list[tuple[float, float]]:
        """The bear and points along the hand's path in front of it: distractors keep
        15 cm from each (the hand is 20 cm wide across its approach)."""
        front = np.array([np.cos(yaw), np.sin(yaw)])
        return [tuple(xy + d * front) for d in (0.0, 0.07, 0.14, 0.21)]

    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        check_layout_objects(layout, OBJECTS, self.name)
        at = layout.placement(BEAR)
        g = self.geometry

        def add(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            body = spec.worldbody.add_body(name=BEAR, pos=[at.pos[0], at.pos[1], config.table.top_z + at.pos[2]],
                                           quat=list(yaw_quat(at.yaw)))
            body.add_freejoint(name=f"{BEAR}_free")
            fur, dark = [0.55, 0.36, 0.2, 1.0], [0.15, 0.1, 0.07, 1.0]
            torso, leg, arm, neck, head, ear = g.masses
            capsule, sphere = mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE

            def part(name: str, **kwargs) -> None:
                body.add_geom(name=f"{BEAR}_{name}", rgba=fur, friction=list(g.friction), condim=config.contact_condim,
                              **kwargs)

            part("torso", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[g.torso_radius, g.torso_height / 2, 0],
                 pos=[0, 0, g.torso_height / 2], mass=torso)
            for side in (-1.0, 1.0):
                part(f"leg_{'l' if side > 0 else 'r'}", type=capsule, size=[0.015, 0, 0], mass=leg,
                     fromto=[0.0, side * 0.022, 0.015, 0.05, side * 0.024, 0.015])
                part(f"arm_{'l' if side > 0 else 'r'}", type=capsule, size=[0.011, 0, 0], mass=arm,
                     fromto=[0.0, side * 0.038, 0.058, 0.008, side * 0.044, 0.022])
                part(f"ear_{'l' if side > 0 else 'r'}", type=sphere, size=[0.012, 0, 0], mass=ear,
                     pos=[0.0, side * 0.026, g.head_z + 0.018])
            part("neck", type=capsule, size=[g.neck_radius, 0, 0], mass=neck,
                 fromto=[0, 0, g.torso_height - 0.005, 0, 0, g.torso_height + g.neck_length + 0.005])
            part("head", type=capsule, size=[g.head_radius, 0, 0], mass=head,
                 fromto=[0, -g.head_half_width, g.head_z, 0, g.head_half_width, g.head_z])
            for name, pos, size in (("snout", [0.02, 0, g.head_z - 0.006], 0.011),
                                    ("eye_l", [0.018, 0.012, g.head_z + 0.008], 0.004),
                                    ("eye_r", [0.018, -0.012, g.head_z + 0.008], 0.004)):
                body.add_geom(name=f"{BEAR}_{name}", type=sphere, size=[size, 0, 0], pos=pos, rgba=dark,
                              contype=0, conaffinity=0, mass=0.0, group=1)

        return [add]

    # ------------------------------------------------------------------ state

    def object_state(self, env: TaskEnv) -> np.ndarray:
        goal = self.start_position(env) + np.array([0.0, 0.0, self.lift])
        return rigid_object_state(env, BEAR, goal)

    def start_position(self, env: TaskEnv) -> np.ndarray:
        """(3,) the bear's body origin at the start of the episode, world frame."""
        return placement_position(env, BEAR)

    def lowest_point(self, env: TaskEnv) -> float:
        """World z of the bear's lowest surface point (over its colliding geoms)."""
        model, data = env.model, env.data
        body = model.body(BEAR).id
        lowest = np.inf
        for geom in range(model.ngeom):
            if model.geom_bodyid[geom] != body or (model.geom_contype[geom] == 0 and model.geom_conaffinity[geom] == 0):
                continue
            lowest = min(lowest, _geom_lowest_z(model.geom_type[geom], model.geom_size[geom],
                                                data.geom_xpos[geom], data.geom_xmat[geom].reshape(3, 3)))
        return float(lowest)

    def is_success(self, env: TaskEnv) -> bool:
        return self.lowest_point(env) - env.scene_config.table.top_z >= self.success_height

    # ------------------------------------------------------------------ expert

    def grasp_pose(self, env: TaskEnv) -> np.ndarray:
        """(4, 4) TCP pose pinching the neck left-right, the gripper level.

        The TCP sits on the neck's axis at its middle height. Its z axis (the
        approach) is horizontal, pointing from the bear's front to its back; its x
        axis points down and the fingers (closing along TCP y) press on the neck's
        left and right sides.
        """
        pose = env.body_pose(BEAR)
        neck = pose[:3, 3] + pose[:3, 2] * self.geometry.neck_z
        return level_pose(neck, body_yaw(pose) + np.pi)

    def approach_direction(self, env: TaskEnv) -> np.ndarray:
        """(3,) unit horizontal approach direction (into the bear's front)."""
        return self.grasp_pose(env)[:3, 2]

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        grasp = self.grasp_pose(env)
        approach = grasp[:3, 2]

        def moved(back: float = 0.0, up: float = 0.0) -> np.ndarray:
            pose = grasp.copy()
            pose[:3, 3] += -back * approach + np.array([0.0, 0.0, up])
            return pose

        return [
            Keyframe(moved(back=self.standoff, up=0.08), 0.0, 2.5),  # in front of the bear, above its legs
            Keyframe(moved(back=self.standoff), 0.0, 1.0),  # down to neck height
            Keyframe(grasp, 0.0, 1.5),  # forward: fingers on both sides of the neck
            Keyframe(grasp, 1.0, 0.8),  # pinch
            Keyframe(moved(up=self.lift), 1.0, 2.0),  # lift and hold
        ]


def level_pose(pos: np.ndarray, heading: float) -> np.ndarray:
    """TCP pose with a horizontal approach (TCP z) at `heading` about world z, TCP x down.

    TCP x points down so that the wrist (link 6 sits 14 cm out along the TCP's -x)
    stays above the hand, clear of the table; the fingers close along the
    horizontal TCP y = (-sin, cos, 0).
    """
    c, s = np.cos(heading), np.sin(heading)
    pose = np.eye(4)
    pose[:3, 0] = [0.0, 0.0, -1.0]
    pose[:3, 1] = [-s, c, 0.0]
    pose[:3, 2] = [c, s, 0.0]
    pose[:3, 3] = pos
    return pose


def _geom_lowest_z(kind: int, size: np.ndarray, pos: np.ndarray, rot: np.ndarray) -> float:
    """Lowest world z of a sphere, capsule, cylinder or box geom at (pos, rot)."""
    axis_z = abs(rot[2, 2])
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return pos[2] - size[0]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return pos[2] - size[1] * axis_z - size[0]
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return pos[2] - size[1] * axis_z - size[0] * np.sqrt(max(0.0, 1.0 - axis_z**2))
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return pos[2] - float(np.abs(rot[2]) @ size)
    raise ValueError(f"geom type {kind}: no lowest-point rule (expected sphere, capsule, cylinder or box)")
