"""Drag the basket to the right: grasp an open basket by its right wall and pull it.

The paper's task: "The human demonstration grasps the edge of the basket and pulls it
to the right. The episode is considered successful if the robot grasps the basket /
puts the gripper inside the basket and moves it to any side of the table." Prompt:
"drag the basket to the right".

Simulated analogue. The basket is one rigid free body: a base plate and four thin
walls (an open box, 20 x 16 x 7 cm, 300 g). It rests and slides on the table with
dry friction (plastic on wood, 0.5: about 1.5 N to drag it). The expert pinches
the wall that faces the robot's right, then pulls the basket 20 cm to the right and
lets go. Nothing is welded: the basket moves only through finger contacts.

Directions. "Right" is the robot's right, looking along +x from its base: the world
-y direction (the world frame is the robot base frame, z up; the table top is at
z = `SceneConfig().table.top_z`).

Placement convention: the basket's `Placement.pos` is the centre of its footprint at
the table surface (z = 0 means resting on the table top); yaw turns it about z.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Sequence

import mujoco
import numpy as np

from demodiffusion_core.sim.distractors import sample_distractors
from demodiffusion_core.sim.scene import SceneAddition, SceneConfig, add_free_box
from demodiffusion_core.sim.task import Keyframe, Layout, Placement, Task, TaskEnv
from demodiffusion_core.sim.tasks.common import (
    RIGHT,
    check_layout_objects,
    check_sampling_args,
    placement_position,
    rigid_object_state,
    top_down_pose,
    yaw_quat,
)

BASKET = "basket"
#: ((x range), (y range)) where distractors may stand, metres: wider than the
#: distractor module's default, because this task keeps a whole path clear.
DISTRACTOR_REGION = ((0.30, 0.75), (-0.50, 0.50))
#: Distractors keep this far (x, y) from each point of the kept-clear grid and from
#: each other, metres.
DISTRACTOR_CLEARANCE = 0.11


@dataclass(frozen=True)
class BasketGeometry:
    """The open basket (metres, kilograms).

    Attributes:
        length: outer size along the basket's x.
        width: outer size along the basket's y.
        height: outer height, plate included.
        wall: wall thickness (what the fingers pinch).
        plate: base plate thickness.
        mass: total mass, spread over the plate and walls by volume.
        plate_friction: (sliding, torsional, rolling) of the base plate (plastic on
            wood). The plate has contact priority 1, so this, not the table's 1.0,
            is the coefficient it slides with.
        friction: friction of the walls (what the finger pads touch; MuJoCo takes
            the larger of the pad's and the wall's values).
        grip_depth: how far below the wall's top edge the TCP sits in the expert's
            grasp, so the finger pads (about +-9 mm about the TCP) hold its upper part.
        rgba: colour (RGBA in [0, 1]).
    """

    length: float = 0.20
    width: float = 0.16
    height: float = 0.07
    wall: float = 0.008
    plate: float = 0.008
    mass: float = 0.30
    plate_friction: tuple[float, float, float] = (0.5, 0.005, 0.0001)
    friction: tuple[float, float, float] = (1.0, 0.01, 0.0001)
    grip_depth: float = 0.019
    rgba: tuple[float, float, float, float] = (0.80, 0.62, 0.35, 1.0)

    def walls(self) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
        """(name, centre in the body frame, full size, outward normal) of each wall.

        The body frame's origin is the centre of the footprint at the basket's bottom.
        """
        h = self.height - self.plate
        zc = self.plate + h / 2
        hx, hy, t = self.length / 2, self.width / 2, self.wall
        along_x = np.array([self.length, t, h])  # the right and left walls span the length
        along_y = np.array([t, self.width - 2 * t, h])  # the front and back walls fit between
        return [
            ("wall_right", np.array([0.0, -(hy - t / 2), zc]), along_x, np.array([0.0, -1.0, 0.0])),
            ("wall_left", np.array([0.0, hy - t / 2, zc]), along_x, np.array([0.0, 1.0, 0.0])),
            ("wall_front", np.array([hx - t / 2, 0.0, zc]), along_y, np.array([1.0, 0.0, 0.0])),
            ("wall_back", np.array([-(hx - t / 2), 0.0, zc]), along_y, np.array([-1.0, 0.0, 0.0])),
        ]


#: Largest placement spread accepted: beyond it the region leaves the arm's reach.
MAX_SPREAD = 4.0


class DragBasket(Task):
    """Drag the open basket at least `success_distance` to the robot's right (-y).

    Class attributes (metres, radians, seconds):
        nominal_xy: the basket's footprint centre in the demo scene.
        region_half: half-size of the placement region at spread 1 (like the paper's
            taped area), in x and y.
        yaw_half: half-range of the basket's yaw at spread 1.
        drag_distance: how far the expert pulls (and the goal's offset).
        success_distance: displacement along -y that counts as dragged to the right.
        max_tilt: the basket must end upright: its z axis within this of vertical.
        drag_direction: (3,) unit world direction of the drag (the robot's right, -y);
            the expert pinches the wall that faces it.
    """

    name: ClassVar[str] = "drag_basket"
    prompt: ClassVar[str] = "drag the basket to the right"
    success_rule: ClassVar[str] = (
        "at the end the basket rests upright on the table and its centre has moved at least "
        "12 cm toward the robot's right (world -y) from where it started"
    )
    episode_seconds: ClassVar[float] = 15.0

    geometry: ClassVar[BasketGeometry] = BasketGeometry()
    nominal_xy: ClassVar[tuple[float, float]] = (0.52, 0.10)
    region_half: ClassVar[float] = 0.05
    yaw_half: ClassVar[float] = 0.3
    drag_distance: ClassVar[float] = 0.20
    success_distance: ClassVar[float] = 0.12
    max_tilt: ClassVar[float] = np.deg2rad(20.0)
    drag_direction: ClassVar[tuple[float, float, float]] = tuple(float(v) for v in RIGHT)

    # ------------------------------------------------------------------ layout

    def nominal_layout(self) -> Layout:
        return Layout((Placement(BASKET, (*self.nominal_xy, 0.0), 0.0),))

    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        check_sampling_args(spread, distractors, max_spread=MAX_SPREAD)
        xy = np.asarray(self.nominal_xy) + rng.uniform(-1.0, 1.0, 2) * self.region_half * spread
        yaw = float(rng.uniform(-1.0, 1.0) * self.yaw_half * spread)
        basket = Placement(BASKET, (float(xy[0]), float(xy[1]), 0.0), yaw)
        placed = sample_distractors(
            rng, distractors, self._keep_clear(xy), clearance=DISTRACTOR_CLEARANCE, region=DISTRACTOR_REGION
        )
        return Layout((basket,), placed)

    def _keep_clear(self, xy: np.ndarray) -> list[tuple[float, float]]:
        """Points (4 cm grid) covering the basket's footprint swept along the drag:
        distractors keep 11 cm from each, so none sits on the basket or in its way."""
        g = self.geometry
        reach = np.hypot(g.length, g.width) / 2
        xs = np.arange(-reach, reach + 1e-9, 0.04) + xy[0]
        ys = np.arange(-reach - self.drag_distance, reach + 1e-9, 0.04) + xy[1]
        return [(float(x), float(y)) for x in xs for y in ys]

    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        check_layout_objects(layout, (BASKET,), self.name)
        placement = layout.placement(BASKET)
        geometry = self.geometry

        def add(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            g = geometry
            pos = (placement.pos[0], placement.pos[1], config.table.top_z + placement.pos[2])
            volumes = [g.length * g.width * g.plate] + [float(np.prod(size)) for _, _, size, _ in g.walls()]
            density = g.mass / sum(volumes)
            rgba = g.rgba
            body = add_free_box(
                spec, BASKET, (g.length, g.width, g.plate), pos, mass=density * volumes[0],
                quat_wxyz=yaw_quat(placement.yaw), rgba=rgba, friction=g.plate_friction, condim=config.contact_condim,
            )
            plate = body.geoms[0]
            plate.pos = [0.0, 0.0, g.plate / 2]  # body origin at the bottom centre
            plate.priority = 1  # its own friction applies against the table
            for (name, centre, size, _), volume in zip(g.walls(), volumes[1:]):
                body.add_geom(
                    name=f"{BASKET}_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(size / 2), pos=list(centre),
                    mass=density * volume, rgba=list(rgba), friction=list(g.friction), condim=config.contact_condim,
                )

        return [add]

    # ------------------------------------------------------------------ state

    def start_position(self, env: TaskEnv) -> np.ndarray:
        """(3,) the basket's body origin at the start of the episode, world frame."""
        return placement_position(env, BASKET)

    def goal_position(self, env: TaskEnv) -> np.ndarray:
        """(3,) where the expert drags the basket: `drag_distance` to the right of its start."""
        return self.start_position(env) + self.drag_distance * np.asarray(self.drag_direction)

    def object_state(self, env: TaskEnv) -> np.ndarray:
        return rigid_object_state(env, BASKET, self.goal_position(env))

    def is_success(self, env: TaskEnv) -> bool:
        pose = env.body_pose(BASKET)
        moved_right = float((pose[:3, 3] - self.start_position(env)) @ np.asarray(self.drag_direction))
        upright = pose[2, 2] >= np.cos(self.max_tilt)
        on_table = abs(pose[2, 3] - env.scene_config.table.top_z) < 0.02
        return bool(moved_right >= self.success_distance and upright and on_table)

    # ------------------------------------------------------------------ expert

    def grasp_pose(self, env: TaskEnv) -> np.ndarray:
        """(4, 4) TCP pose pinching the middle of the wall that faces the robot's right.

        The fingers (TCP y) straddle the wall; the TCP sits `geometry.grip_depth`
        below the wall's top edge. The hand stays 2.5 cm above the rim.
        """
        pose = env.body_pose(BASKET)
        rot, origin = pose[:3, :3], pose[:3, 3]
        walls = self.geometry.walls()
        direction = np.asarray(self.drag_direction)
        _, centre, size, normal = max(walls, key=lambda w: float((rot @ w[3]) @ direction))
        top = origin + rot @ (centre + np.array([0.0, 0.0, size[2] / 2]))
        along = rot @ (np.array([1.0, 0.0, 0.0]) if abs(normal[1]) > 0.5 else np.array([0.0, 1.0, 0.0]))
        yaw = float(np.arctan2(along[1], along[0]))
        return top_down_pose(top - np.array([0.0, 0.0, self.geometry.grip_depth]), yaw)

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        grasp = self.grasp_pose(env)

        def shifted(dz: float = 0.0, along_right: float = 0.0) -> np.ndarray:
            pose = grasp.copy()
            pose[:3, 3] += np.array([0.0, 0.0, dz]) + along_right * np.asarray(self.drag_direction)
            return pose

        d = self.drag_distance
        return [
            Keyframe(shifted(dz=0.12), 0.0, 2.0),  # above the wall
            Keyframe(shifted(), 0.0, 1.5),  # fingers down around it
            Keyframe(shifted(), 1.0, 0.8),  # pinch
            Keyframe(shifted(along_right=d), 1.0, 2.5),  # drag to the right
            Keyframe(shifted(along_right=d), 0.0, 0.6),  # let go
            Keyframe(shifted(dz=0.12, along_right=d), 0.0, 1.2),  # lift clear
        ]
