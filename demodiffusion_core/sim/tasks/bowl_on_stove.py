"""Pick and place the bowl on the stove.

The paper's task: "pick up the bowl and place on the stove on the right side of the
table. The episode is considered successful if the bowl is successfully placed on the
stove." Prompt: "pick and place the bowl on the stove".

Simulated analogue. The bowl is one rigid free body: a base disk inside a ring of
twelve thin vertical wall boxes (13 cm across, 4.5 cm tall, 8 mm walls, 150 g),
standing on the walls' bottom edges (a foot ring; the disk floats 1 mm above the
table). It is wider than the 8 cm gripper, so the expert pinches the rim: one finger
inside the bowl, one outside, on the wall facing the robot. The stove is a fixed flat
box (26 x 26 x 2 cm, with four drawn burners) on the robot's right. The expert lifts
the bowl by its rim, carries it over the stove, lowers it until it almost touches
and lets go. Nothing is welded: the bowl moves only through finger contacts, and
while held by one side it hangs a little tilted under its own weight.

Directions. "Right" is the robot's right, looking along +x from its base: the world
-y direction (the world frame is the robot base frame, z up; the table top is at
z = `SceneConfig().table.top_z`).

Placement convention: `Placement.pos` of each object is its body origin relative to
the table top: the bowl's is the centre of its footprint (z = 0: standing on the
table), the stove's the centre of its bottom face (z = 0: on the table). Yaw turns
an object about z.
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
    check_layout_objects,
    check_sampling_args,
    rectangle_corners,
    rigid_object_state,
    top_down_pose,
    touches_robot,
    yaw_quat,
)

BOWL = "bowl"
STOVE = "stove"
OBJECTS = (BOWL, STOVE)
#: The robot's direction from the workspace, in the world frame (the bowl is grasped
#: by the wall facing it).
TOWARD_ROBOT = np.array([-1.0, 0.0, 0.0])


@dataclass(frozen=True)
class BowlGeometry:
    """The bowl (metres, kilograms).

    Attributes:
        radius: outer radius of the wall ring (at the walls' flat faces' middles).
        wall: wall thickness (what the fingers pinch).
        height: wall height, from the table to the rim.
        walls: number of wall boxes around the ring.
        base: thickness of the base disk.
        mass: total mass, spread over the parts by volume.
        friction: (sliding, torsional, rolling).
        rgba: colour (RGBA in [0, 1]).
    """

    radius: float = 0.065
    wall: float = 0.008
    height: float = 0.045
    walls: int = 12
    base: float = 0.006
    mass: float = 0.15
    friction: tuple[float, float, float] = (1.0, 0.01, 0.0001)
    rgba: tuple[float, float, float, float] = (0.85, 0.88, 0.95, 1.0)

    @property
    def wall_radius(self) -> float:
        """Distance from the bowl's axis to the middle of each wall's thickness."""
        return self.radius - self.wall / 2

    def wall_boxes(self) -> list[tuple[float, np.ndarray, np.ndarray]]:
        """(angle, centre in the body frame, full size (radial, tangential, height)) per wall.

        The walls' outer faces form a regular polygon around the axis; adjacent walls
        overlap at the corners (one body, so they do not collide with each other).
        """
        length = 2 * self.radius * np.tan(np.pi / self.walls)
        boxes = []
        for k in range(self.walls):
            angle = 2 * np.pi * k / self.walls
            centre = np.array([self.wall_radius * np.cos(angle), self.wall_radius * np.sin(angle), self.height / 2])
            boxes.append((angle, centre, np.array([self.wall, length, self.height])))
        return boxes


@dataclass(frozen=True)
class StoveGeometry:
    """The stove: a fixed flat box (metres); `rgba` is its colour."""

    size: tuple[float, float, float] = (0.26, 0.26, 0.02)
    friction: tuple[float, float, float] = (0.8, 0.01, 0.0001)
    rgba: tuple[float, float, float, float] = (0.2, 0.2, 0.22, 1.0)


class BowlOnStove(Task):
    """Pick up the bowl by its rim and put it down on the stove on the robot's right (-y).

    Class attributes (metres, radians, seconds):
        nominal_bowl: the bowl's centre (x, y) in the demo scene.
        nominal_stove: the stove's centre (x, y) in the demo scene (on the right).
        bowl_region_half: half-size of the bowl's placement square at spread 1 (like
            the paper's taped area).
        bowl_yaw_half: half-range of the bowl's yaw at spread 1.
        stove_region_half: half-size of the stove's placement square at spread 1.
        stove_yaw_half: half-range of the stove's yaw at spread 1.
        min_gap: the bowl starts at least this far (edge to edge, in xy) from the stove.
        grasp_depth: the TCP sits this far below the rim (the finger pads reach
            about 9 mm above and below the TCP).
        lift_z: height of the TCP while carrying (the bowl clears 10 cm distractors).
        release_gap: the bowl's bottom is this far above the stove top when released.
        max_rest_height: success needs the bowl's bottom within this of the stove top.
        max_tilt: success needs the bowl's axis within this of vertical.
    """

    name: ClassVar[str] = "bowl_on_stove"
    prompt: ClassVar[str] = "pick and place the bowl on the stove"
    success_rule: ClassVar[str] = (
        "at the end the bowl stands upright (axis within 20 degrees of vertical) on the stove: its centre "
        "is over the stove top, its bottom within 1.5 cm above it, and no robot geom touches it"
    )
    episode_seconds: ClassVar[float] = 13.0

    bowl: ClassVar[BowlGeometry] = BowlGeometry()
    stove: ClassVar[StoveGeometry] = StoveGeometry()
    nominal_bowl: ClassVar[tuple[float, float]] = (0.52, 0.10)
    nominal_stove: ClassVar[tuple[float, float]] = (0.50, -0.22)
    bowl_region_half: ClassVar[float] = 0.05
    bowl_yaw_half: ClassVar[float] = np.pi / 6
    stove_region_half: ClassVar[float] = 0.03
    stove_yaw_half: ClassVar[float] = 0.15
    min_gap: ClassVar[float] = 0.03
    grasp_depth: ClassVar[float] = 0.016
    lift_z: ClassVar[float] = 0.20
    release_gap: ClassVar[float] = 0.006
    max_rest_height: ClassVar[float] = 0.015
    max_tilt: ClassVar[float] = np.deg2rad(20.0)

    # ------------------------------------------------------------------ layout

    def nominal_layout(self) -> Layout:
        return Layout((Placement(BOWL, (*self.nominal_bowl, 0.0), 0.0), Placement(STOVE, (*self.nominal_stove, 0.0), 0.0)))

    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        """Bowl within +-5 cm and +-30 degrees of nominal, stove within +-3 cm and
        +-0.15 rad (at spread 1); draws again while the bowl would start closer than
        `min_gap` to the stove."""
        check_sampling_args(spread, distractors)
        for _ in range(100):
            bowl_xy = np.asarray(self.nominal_bowl) + rng.uniform(-1, 1, 2) * self.bowl_region_half * spread
            bowl_yaw = float(rng.uniform(-1, 1) * self.bowl_yaw_half * spread)
            stove_xy = np.asarray(self.nominal_stove) + rng.uniform(-1, 1, 2) * self.stove_region_half * spread
            stove_yaw = float(rng.uniform(-1, 1) * self.stove_yaw_half * spread)
            if self._gap(bowl_xy, stove_xy, stove_yaw) >= self.min_gap:
                break
        else:
            raise RuntimeError(f"no bowl placement {self.min_gap} m clear of the stove at spread {spread}")
        objects = (
            Placement(BOWL, (float(bowl_xy[0]), float(bowl_xy[1]), 0.0), bowl_yaw),
            Placement(STOVE, (float(stove_xy[0]), float(stove_xy[1]), 0.0), stove_yaw),
        )
        return Layout(objects, sample_distractors(rng, distractors, self._keep_clear(bowl_xy, stove_xy, stove_yaw), clearance=0.12))

    def _stove_corners(self, xy: np.ndarray, yaw: float, inset: float = 0.0) -> np.ndarray:
        return rectangle_corners(xy, yaw, self.stove.size[0] / 2 - inset, self.stove.size[1] / 2 - inset)

    def _gap(self, bowl_xy: np.ndarray, stove_xy: np.ndarray, stove_yaw: float) -> float:
        """Edge-to-edge xy distance between the bowl (a disk) and the stove (a rectangle)."""
        c, s = np.cos(stove_yaw), np.sin(stove_yaw)
        local = np.array([[c, s], [-s, c]]) @ (bowl_xy - stove_xy)
        half = np.array(self.stove.size[:2]) / 2
        return float(np.linalg.norm(np.maximum(np.abs(local) - half, 0.0))) - self.bowl.radius

    def _keep_clear(self, bowl_xy: np.ndarray, stove_xy: np.ndarray, stove_yaw: float) -> list[tuple[float, float]]:
        """Points distractors keep 12 cm from: the bowl's centre, where the outer finger
        and the hand come down beside it, and a grid over the stove top."""
        r = self.bowl.radius
        points = [bowl_xy, bowl_xy + (r + 0.03) * TOWARD_ROBOT[:2], bowl_xy + (r + 0.09) * TOWARD_ROBOT[:2]]
        corners = self._stove_corners(stove_xy, stove_yaw, inset=0.02)
        for u in np.linspace(0.0, 1.0, 3):
            for v in np.linspace(0.0, 1.0, 3):
                points.append((1 - u) * ((1 - v) * corners[2] + v * corners[1]) + u * ((1 - v) * corners[3] + v * corners[0]))
        return [tuple(map(float, p)) for p in points]

    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        check_layout_objects(layout, OBJECTS, self.name)
        bowl_at, stove_at = layout.placement(BOWL), layout.placement(STOVE)
        bowl, stove = self.bowl, self.stove

        def add(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            top = config.table.top_z
            size = np.asarray(stove.size)
            s = spec.worldbody.add_body(name=STOVE, pos=[stove_at.pos[0], stove_at.pos[1], top + stove_at.pos[2]],
                                        quat=list(yaw_quat(stove_at.yaw)))
            s.add_geom(name=f"{STOVE}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(size / 2), pos=[0, 0, size[2] / 2],
                       rgba=list(stove.rgba), friction=list(stove.friction))
            for i, (bx, by) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
                s.add_geom(name=f"{STOVE}_burner_{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.04, 0.0005, 0],
                           pos=[bx * size[0] / 4, by * size[1] / 4, size[2] + 0.0005], rgba=[0.55, 0.12, 0.08, 1.0],
                           contype=0, conaffinity=0, group=1)

            b = spec.worldbody.add_body(name=BOWL, pos=[bowl_at.pos[0], bowl_at.pos[1], top + bowl_at.pos[2]],
                                        quat=list(yaw_quat(bowl_at.yaw)))
            b.add_freejoint(name=f"{BOWL}_free")
            inner = bowl.radius - bowl.wall
            walls = bowl.wall_boxes()
            volumes = [np.pi * inner**2 * bowl.base] + [float(np.prod(size)) for *_, size in walls]
            density = bowl.mass / sum(volumes)
            rgba, common = list(bowl.rgba), {"friction": list(bowl.friction), "condim": config.contact_condim}
            b.add_geom(name=f"{BOWL}_base", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[inner + 0.001, bowl.base / 2, 0],
                       pos=[0, 0, 0.001 + bowl.base / 2], mass=density * volumes[0], rgba=rgba, **common)
            for k, ((angle, centre, size), volume) in enumerate(zip(walls, volumes[1:])):
                b.add_geom(name=f"{BOWL}_wall_{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(size / 2), pos=list(centre),
                           quat=list(yaw_quat(angle)), mass=density * volume, rgba=rgba, **common)

        return [add]

    # ------------------------------------------------------------------ state

    def stove_top_centre(self, env: TaskEnv) -> np.ndarray:
        """(3,) centre of the stove's top face, world frame."""
        pose = env.body_pose(STOVE)
        return pose[:3, 3] + pose[:3, 2] * self.stove.size[2]

    def object_state(self, env: TaskEnv) -> np.ndarray:
        return rigid_object_state(env, BOWL, self.stove_top_centre(env))

    def is_success(self, env: TaskEnv) -> bool:
        bowl = env.body_pose(BOWL)
        stove = env.body_pose(STOVE)
        top = self.stove_top_centre(env)
        local = stove[:3, :3].T @ (bowl[:3, 3] - top)
        over = bool(np.all(np.abs(local[:2]) < np.array(self.stove.size[:2]) / 2))
        resting = -0.005 <= local[2] <= self.max_rest_height
        upright = bowl[2, 2] >= np.cos(self.max_tilt)
        return bool(over and resting and upright and not touches_robot(env, BOWL))

    # ------------------------------------------------------------------ expert

    def grasp_wall(self, env: TaskEnv) -> tuple[np.ndarray, np.ndarray]:
        """World (rim point, outward unit normal) of the wall facing the robot most.

        The rim point is the middle of the wall's top edge, halfway through its
        thickness."""
        pose = env.body_pose(BOWL)
        rot, origin = pose[:3, :3], pose[:3, 3]
        angle, centre, size = max(self.bowl.wall_boxes(), key=lambda w: float(rot[:, :2] @ [np.cos(w[0]), np.sin(w[0])] @ TOWARD_ROBOT))
        normal = rot @ np.array([np.cos(angle), np.sin(angle), 0.0])
        return origin + rot @ (centre + np.array([0.0, 0.0, size[2] / 2])), normal

    def grasp_pose(self, env: TaskEnv) -> np.ndarray:
        """(4, 4) TCP pose pinching the robot-facing wall `grasp_depth` below the rim,
        from above: the fingers close along the wall's normal, one inside the bowl."""
        rim, normal = self.grasp_wall(env)
        tangent_yaw = float(np.arctan2(normal[1], normal[0])) + np.pi / 2
        return top_down_pose(rim - np.array([0.0, 0.0, self.grasp_depth]), tangent_yaw)

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        grasp = self.grasp_pose(env)
        bowl = env.body_pose(BOWL)[:3, 3]
        stove = self.stove_top_centre(env)
        offset = grasp[:3, 3] - bowl  # TCP relative to the bowl's bottom centre, kept while carrying

        def at(xy: np.ndarray, z: float) -> np.ndarray:
            pose = grasp.copy()
            pose[:3, 3] = [xy[0], xy[1], z]
            return pose

        g = grasp[:3, 3]
        place_xy = stove[:2] + offset[:2]
        place_z = stove[2] + self.release_gap + offset[2]
        return [
            Keyframe(at(g[:2], g[2] + 0.12), 0.0, 2.0),  # above the near rim
            Keyframe(grasp, 0.0, 1.3),  # fingers down, one on each side of the wall
            Keyframe(grasp, 1.0, 0.8),  # pinch
            Keyframe(at(g[:2], self.lift_z), 1.0, 1.5),  # lift
            Keyframe(at(place_xy, self.lift_z), 1.0, 2.2),  # carry over the stove
            Keyframe(at(place_xy, place_z), 1.0, 1.5),  # lower to just above it
            Keyframe(at(place_xy, place_z), 0.0, 0.6),  # let go
            Keyframe(at(place_xy, place_z + 0.12), 0.0, 1.0),  # retreat upward
        ]
