"""Iron the curtain: slide the ironing machine to the right, onto the curtain.

The paper's task ("Iron Curtain"): "grasp the ironing machine located at the center of
the table and slide it to the right side of the curtain. The episode is considered
successful if the robot grasps/pushes the ironing machine to any part of the
curtain." Prompt: "move the ironing machine to the right".

Simulated analogue. The iron is one rigid free body (700 g): a soleplate-and-body
box (16 x 8 x 3.5 cm, long axis along its x, "pointing" forward) and a closed handle
on top (a grip block 10 x 2.4 x 4.5 cm, dark, along the body's x). The
soleplate glides (friction 0.3 against the table: its geom has contact priority 1,
so its own coefficient is used); the handle has ordinary friction. The curtain is a
flat cloth patch lying on the table to the right of the iron: a light blue 1 mm box
that collides with nothing (`CURTAIN_COLLISION_BIT`), so the iron slides over it as
over the table. The expert
pinches the handle from above and slides the iron on the table onto the
curtain's centre, then lets go.

Directions. "Right" is the robot's right, looking along +x from its base: the world
-y direction (world frame = robot base frame, z up; table top at
`SceneConfig().table.top_z`).

Placement convention: `Placement.pos` of the iron and of the curtain is the centre of
the footprint at the table surface (z = 0: resting on the table top); yaw turns it
about z. The curtain's size is fixed (`curtain_size`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Sequence

import mujoco
import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.distractors import sample_distractors
from demodiffusion_core.sim.scene import SceneAddition, SceneConfig, add_free_box
from demodiffusion_core.sim.task import Keyframe, Layout, Placement, Task, TaskEnv
from demodiffusion_core.sim.tasks.common import (
    body_yaw,
    check_layout_objects,
    check_sampling_args,
    grid_points,
    placement_position,
    rectangle_corners,
    rigid_object_state,
    top_down_pose,
    yaw_matrix,
    yaw_quat,
)

IRON = "iron"
CURTAIN = "curtain"
#: The curtain's collision bitmask (contype = conaffinity): a bit no other geom in the
#: scene carries, so it collides with nothing. (A geom with no bits at all would be
#: dropped at compile time: the URDF import sets the compiler's `discardvisual`.)
CURTAIN_COLLISION_BIT = 2
#: ((x range), (y range)) where distractors may stand, metres: wider than the
#: distractor module's default, because this task keeps a whole path clear.
DISTRACTOR_REGION = ((0.30, 0.75), (-0.50, 0.50))
#: Distractors keep this far (x, y) from each point of the kept-clear grid and from
#: each other, metres.
DISTRACTOR_CLEARANCE = 0.11


@dataclass(frozen=True)
class IronGeometry:
    """The iron (metres, kilograms). The body origin is the centre of its footprint
    at the bottom; x is the long axis.

    Attributes:
        base: (x, y, z) full size of the soleplate-and-body box.
        handle: (x, y, z) full size of the grip block on the body's top (what the
            fingers pinch). It is closed (no gap under it): an open loop handle
            let a finger wedge under the bar when the arm was jostled, and the
            iron then hung on the opened gripper.
        grip_depth: how far below the handle's top the TCP sits in the expert's
            grasp, so the finger pads (about +-9 mm about the TCP) hold its upper part.
        base_mass, handle_mass: masses of the body and of the handle.
        soleplate_friction: (sliding, torsional, rolling) of the body box; it has
            contact priority 1, so this is the coefficient against the table.
        handle_friction: friction of the handle geom (against the finger pads MuJoCo
            takes the larger of the two values).
        rgba, handle_rgba: colours of the body and of the handle (RGBA in [0, 1]).
    """

    base: tuple[float, float, float] = (0.16, 0.08, 0.035)
    handle: tuple[float, float, float] = (0.10, 0.024, 0.045)
    grip_depth: float = 0.012
    base_mass: float = 0.62
    handle_mass: float = 0.08
    soleplate_friction: tuple[float, float, float] = (0.3, 0.005, 0.0001)
    handle_friction: tuple[float, float, float] = (1.0, 0.01, 0.0001)
    rgba: tuple[float, float, float, float] = (0.85, 0.15, 0.2, 1.0)
    handle_rgba: tuple[float, float, float, float] = (0.2, 0.2, 0.25, 1.0)

    @property
    def grasp_z(self) -> float:
        """Height of the expert's TCP above the iron's bottom when it holds the handle."""
        return self.base[2] + self.handle[2] - self.grip_depth

    def footprint(self, pose: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(4, 2) world (x, y) corners, in order, of the soleplate for a body pose (4, 4),
        grown by `margin` metres on every side."""
        hx, hy = self.base[0] / 2 + margin, self.base[1] / 2 + margin
        local = np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])
        return (local @ pose[:3, :3].T + pose[:3, 3])[:, :2]


def rectangles_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex quadrilaterals (4, 2), corners in order, overlap (with area).

    Separating-axis test on the edge normals of both.
    """
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


#: Largest placement spread accepted: beyond it the region leaves the arm's reach.
MAX_SPREAD = 4.0


class IronRight(Task):
    """Slide the iron to the right until its soleplate overlaps the curtain patch.

    Class attributes (metres, radians, seconds):
        nominal_iron_xy, nominal_curtain_xy: footprint centres in the demo scene.
        curtain_size: (x, y) size of the curtain patch; curtain_rgba: its colour.
        region_half, yaw_half: the iron's placement region (half-size in x and y)
            and yaw half-range at spread 1 (like the paper's taped area).
        curtain_jitter: half-size of the curtain's placement region at spread 1.
        min_gap: at the start, the iron's footprint is at least this far (along the
            curtain's edge normals) from the curtain; layouts that violate it are
            redrawn (it only matters at large spreads).
        max_tilt: the iron must end upright: its z axis within this of vertical.
    """

    name: ClassVar[str] = "iron_right"
    prompt: ClassVar[str] = "move the ironing machine to the right"
    success_rule: ClassVar[str] = (
        "at the end the iron rests upright on the table and its soleplate's footprint overlaps "
        "the curtain patch to its right (world -y)"
    )
    episode_seconds: ClassVar[float] = 15.0

    geometry: ClassVar[IronGeometry] = IronGeometry()
    nominal_iron_xy: ClassVar[tuple[float, float]] = (0.50, 0.0)
    nominal_curtain_xy: ClassVar[tuple[float, float]] = (0.50, -0.25)
    curtain_size: ClassVar[tuple[float, float]] = (0.30, 0.20)
    curtain_rgba: ClassVar[tuple[float, float, float, float]] = (0.55, 0.75, 0.95, 1.0)
    region_half: ClassVar[float] = 0.05
    yaw_half: ClassVar[float] = 0.3
    curtain_jitter: ClassVar[float] = 0.02
    min_gap: ClassVar[float] = 0.02
    max_tilt: ClassVar[float] = np.deg2rad(20.0)

    # ------------------------------------------------------------------ layout

    def nominal_layout(self) -> Layout:
        return Layout((
            Placement(IRON, (*self.nominal_iron_xy, 0.0), 0.0),
            Placement(CURTAIN, (*self.nominal_curtain_xy, 0.0), 0.0),
        ))

    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        check_sampling_args(spread, distractors, max_spread=MAX_SPREAD)
        for _ in range(100):
            iron_xy = np.asarray(self.nominal_iron_xy) + rng.uniform(-1.0, 1.0, 2) * self.region_half * spread
            yaw = float(rng.uniform(-1.0, 1.0) * self.yaw_half * spread)
            curtain_xy = np.asarray(self.nominal_curtain_xy) + rng.uniform(-1.0, 1.0, 2) * self.curtain_jitter * spread
            iron = Placement(IRON, (float(iron_xy[0]), float(iron_xy[1]), 0.0), yaw)
            curtain = Placement(CURTAIN, (float(curtain_xy[0]), float(curtain_xy[1]), 0.0), 0.0)
            if not rectangles_overlap(self._grown_footprint(iron, self.min_gap), self._curtain_corners(curtain)):
                break
        else:
            raise ValidationError(f"spread: {spread} is too large: no layout keeps the iron off the curtain")
        avoid = self._keep_clear(iron_xy, curtain_xy)
        placed = sample_distractors(rng, distractors, avoid, clearance=DISTRACTOR_CLEARANCE, region=DISTRACTOR_REGION)
        return Layout((iron, curtain), placed)

    def _grown_footprint(self, iron: Placement, margin: float) -> np.ndarray:
        pose = np.eye(4)
        pose[:3, :3] = yaw_matrix(iron.yaw)
        pose[:3, 3] = iron.pos
        return self.geometry.footprint(pose, margin)

    def _curtain_corners(self, curtain: Placement) -> np.ndarray:
        half_x, half_y = self.curtain_size[0] / 2, self.curtain_size[1] / 2
        return rectangle_corners(np.array(curtain.pos[:2]), curtain.yaw, half_x, half_y)

    def _keep_clear(self, iron_xy: np.ndarray, curtain_xy: np.ndarray) -> list[tuple[float, float]]:
        """Points (4 cm grid) covering the iron's path and the curtain: distractors
        keep 11 cm from each, so none sits on the iron, in its way or on the curtain."""
        reach = np.hypot(*self.geometry.base[:2]) / 2
        lo = np.minimum(iron_xy - reach, curtain_xy - np.asarray(self.curtain_size) / 2)
        hi = np.maximum(iron_xy + reach, curtain_xy + np.asarray(self.curtain_size) / 2)
        return grid_points(lo, hi)

    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        check_layout_objects(layout, (IRON, CURTAIN), self.name)
        iron = layout.placement(IRON)
        curtain = layout.placement(CURTAIN)
        g = self.geometry
        curtain_size = self.curtain_size
        curtain_rgba = self.curtain_rgba

        def add_curtain(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            thickness = 0.001
            body = spec.worldbody.add_body(
                name=CURTAIN, pos=[curtain.pos[0], curtain.pos[1], config.table.top_z + curtain.pos[2]],
                quat=list(yaw_quat(curtain.yaw)),
            )
            body.add_geom(
                name=f"{CURTAIN}_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[curtain_size[0] / 2, curtain_size[1] / 2, thickness / 2], pos=[0.0, 0.0, thickness / 2],
                rgba=list(curtain_rgba), contype=CURTAIN_COLLISION_BIT, conaffinity=CURTAIN_COLLISION_BIT,
            )

        def add_iron(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            pos = (iron.pos[0], iron.pos[1], config.table.top_z + iron.pos[2])
            body = add_free_box(
                spec, IRON, g.base, pos, mass=g.base_mass, quat_wxyz=yaw_quat(iron.yaw),
                rgba=g.rgba, friction=g.soleplate_friction, condim=config.contact_condim,
            )
            sole = body.geoms[0]
            sole.pos = [0.0, 0.0, g.base[2] / 2]
            sole.priority = 1  # its low friction wins against the table
            handle = dict(type=mujoco.mjtGeom.mjGEOM_BOX, rgba=list(g.handle_rgba),
                          friction=list(g.handle_friction), condim=config.contact_condim)
            body.add_geom(name=f"{IRON}_handle", size=[v / 2 for v in g.handle],
                          pos=[0.0, 0.0, g.base[2] + g.handle[2] / 2], mass=g.handle_mass, **handle)

        return [add_curtain, add_iron]

    # ------------------------------------------------------------------ state

    def goal_position(self, env: TaskEnv) -> np.ndarray:
        """(3,) the curtain's centre at the table surface, world frame."""
        return placement_position(env, CURTAIN)

    def object_state(self, env: TaskEnv) -> np.ndarray:
        return rigid_object_state(env, IRON, self.goal_position(env))

    def on_curtain(self, env: TaskEnv) -> bool:
        """Whether the soleplate's footprint overlaps the curtain patch (in x, y)."""
        footprint = self.geometry.footprint(env.body_pose(IRON))
        return rectangles_overlap(footprint, self._curtain_corners(env.layout.placement(CURTAIN)))

    def is_success(self, env: TaskEnv) -> bool:
        pose = env.body_pose(IRON)
        upright = pose[2, 2] >= np.cos(self.max_tilt)
        on_table = abs(pose[2, 3] - env.scene_config.table.top_z) < 0.02
        return bool(upright and on_table and self.on_curtain(env))

    # ------------------------------------------------------------------ expert

    def grasp_pose(self, env: TaskEnv) -> np.ndarray:
        """(4, 4) TCP pose pinching the middle of the handle across its width.

        The TCP x axis runs along the handle (the iron's x), the fingers close across
        it; the TCP sits `grip_depth` below the handle's top, so the pads (about
        +-9 mm about the TCP) hold its upper part, 2 cm clear of the body below.
        """
        pose = env.body_pose(IRON)
        grip = pose[:3, 3] + pose[:3, :3] @ np.array([0.0, 0.0, self.geometry.grasp_z])
        yaw = body_yaw(pose)
        return top_down_pose(grip, yaw)

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        grasp = self.grasp_pose(env)
        iron_xy = env.body_pose(IRON)[:2, 3]
        shift = np.zeros(3)
        shift[:2] = self.goal_position(env)[:2] - iron_xy

        def moved(dz: float = 0.0, slide: bool = False) -> np.ndarray:
            pose = grasp.copy()
            pose[:3, 3] += np.array([0.0, 0.0, dz]) + (shift if slide else 0.0)
            return pose

        return [
            Keyframe(moved(dz=0.12), 0.0, 2.0),  # above the handle
            Keyframe(moved(), 0.0, 1.5),  # fingers down around the handle
            Keyframe(moved(), 1.0, 0.8),  # pinch
            Keyframe(moved(slide=True), 1.0, 3.0),  # slide onto the curtain
            Keyframe(moved(slide=True), 0.0, 0.6),  # let go
            Keyframe(moved(dz=0.12, slide=True), 0.0, 1.2),  # lift clear
        ]
