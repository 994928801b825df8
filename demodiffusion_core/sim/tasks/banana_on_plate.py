"""Pick and place the banana on the plate.

The paper's task: "pick up the toy banana and place on the plate on the right side of
the table. The episode is considered successful if the banana is successfully placed
on the plate." Prompt: "pick and place the banana on the plate".

Simulated analogue. The toy banana is one rigid free body of three capsules lying on
the table, a straight middle segment (the part the fingers pinch) and two end
segments bent 30 degrees toward the banana's +y, 20 cm long and 3.6 cm thick, 120 g.
The plate is a free flat cylinder, 20 cm across and 1.2 cm thick, 300 g, on the
robot's right. The expert pinches the middle segment across its width from above,
lifts it, carries it over the plate, lowers it to just above the plate and lets go.
Nothing is welded: the banana moves only through finger contacts, and lands on the
plate under gravity.

Directions. "Right" is the robot's right, looking along +x from its base: the world
-y direction (the world frame is the robot base frame, z up; the table top is at
z = `SceneConfig().table.top_z`).

Placement convention: `Placement.pos` of each object is its body origin relative to
the table top (z = 0: resting on the table). The banana's origin is the bottom of its
middle segment's centre; the plate's is the centre of its bottom face. Yaw turns an
object about z.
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
    place_xy,
    rigid_object_state,
    top_down_pose,
    touches_robot,
    yaw_quat,
)

BANANA = "banana"
PLATE = "plate"
OBJECTS = (BANANA, PLATE)


@dataclass(frozen=True)
class BananaGeometry:
    """The toy banana (metres, radians, kilograms).

    Attributes:
        radius: capsule radius (the banana is 2 * radius thick: fits the 8 cm gripper).
        middle_half: half-length of the straight middle segment's axis.
        end_half: half-length of each end segment's axis.
        bend: angle of the end segments to the middle one, toward the banana's +y.
        mass: total mass, spread over the capsules by volume.
        friction: (sliding, torsional, rolling); MuJoCo takes the larger of the two
            geoms' values in a contact (the table has 1.0, the finger pads 1.5).
    """

    radius: float = 0.018
    middle_half: float = 0.045
    end_half: float = 0.022
    bend: float = np.deg2rad(30.0)
    mass: float = 0.12
    friction: tuple[float, float, float] = (1.0, 0.01, 0.0001)

    def segments(self) -> list[tuple[str, np.ndarray, float, float]]:
        """(name, axis centre in the body frame, yaw of the axis, half-length) per capsule."""
        r, m, e, b = self.radius, self.middle_half, self.end_half, self.bend
        tip = np.array([m + e * np.cos(b), e * np.sin(b), r])
        return [
            ("middle", np.array([0.0, 0.0, r]), 0.0, m),
            ("end_a", tip, b, e),
            ("end_b", tip * np.array([-1.0, 1.0, 1.0]), -b, e),
        ]

    def endpoints(self) -> np.ndarray:
        """(4, 2) xy of the end segments' axis endpoints in the body frame (for spacing checks)."""
        pts = []
        for _, centre, yaw, half in self.segments()[1:]:
            d = half * np.array([np.cos(yaw), np.sin(yaw)])
            pts += [centre[:2] - d, centre[:2] + d]
        return np.array(pts)


@dataclass(frozen=True)
class PlateGeometry:
    """The plate: a flat free cylinder (metres, kilograms)."""

    radius: float = 0.10
    thickness: float = 0.012
    mass: float = 0.30
    friction: tuple[float, float, float] = (1.0, 0.01, 0.0001)


def _segment_point_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    ab = b - a
    t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return float(np.linalg.norm(a + t * ab - p))


class BananaOnPlate(Task):
    """Pick up the toy banana and put it down on the plate on the robot's right (-y).

    Class attributes (metres, radians, seconds):
        nominal_banana: the banana's origin (x, y) in the demo scene.
        nominal_plate: the plate's centre (x, y) in the demo scene (on the right).
        banana_region_half: half-size of the banana's placement square at spread 1
            (like the paper's taped area).
        banana_yaw_half: half-range of the banana's yaw at spread 1.
        plate_region_half: half-size of the plate's placement square at spread 1.
        min_gap: the banana starts at least this far (edge to edge, in xy) from the plate.
        lift_z: height of the TCP while carrying (the banana clears 10 cm distractors).
        release_gap: the banana's bottom is this far above the plate top when released.
        max_rest_height: success needs the banana's middle segment bottom within this
            of the plate top (resting on it, not hovering or stacked on something).
    """

    name: ClassVar[str] = "banana_on_plate"
    prompt: ClassVar[str] = "pick and place the banana on the plate"
    success_rule: ClassVar[str] = (
        "at the end the banana's centre (the middle of its middle segment) lies within the plate's "
        "radius in xy, its bottom rests within 1.5 cm above the plate top, and no robot geom touches it"
    )
    episode_seconds: ClassVar[float] = 12.0

    banana: ClassVar[BananaGeometry] = BananaGeometry()
    plate: ClassVar[PlateGeometry] = PlateGeometry()
    nominal_banana: ClassVar[tuple[float, float]] = (0.50, 0.08)
    nominal_plate: ClassVar[tuple[float, float]] = (0.48, -0.20)
    banana_region_half: ClassVar[float] = 0.05
    banana_yaw_half: ClassVar[float] = 0.5
    plate_region_half: ClassVar[float] = 0.03
    min_gap: ClassVar[float] = 0.02
    lift_z: ClassVar[float] = 0.20
    release_gap: ClassVar[float] = 0.008
    max_rest_height: ClassVar[float] = 0.015

    # ------------------------------------------------------------------ layout

    def nominal_layout(self) -> Layout:
        return Layout((Placement(BANANA, (*self.nominal_banana, 0.0), 0.0), Placement(PLATE, (*self.nominal_plate, 0.0), 0.0)))

    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        """Banana within +-5 cm and +-0.5 rad of nominal, plate within +-3 cm (at spread 1);
        draws again while the banana would start closer than `min_gap` to the plate."""
        check_sampling_args(spread, distractors)
        for _ in range(100):
            banana_xy = np.asarray(self.nominal_banana) + rng.uniform(-1, 1, 2) * self.banana_region_half * spread
            yaw = float(rng.uniform(-1, 1) * self.banana_yaw_half * spread)
            plate_xy = np.asarray(self.nominal_plate) + rng.uniform(-1, 1, 2) * self.plate_region_half * spread
            if self._gap(banana_xy, yaw, plate_xy) >= self.min_gap:
                break
        else:
            raise RuntimeError(f"no banana placement {self.min_gap} m clear of the plate at spread {spread}")
        objects = (
            Placement(BANANA, (float(banana_xy[0]), float(banana_xy[1]), 0.0), yaw),
            Placement(PLATE, (float(plate_xy[0]), float(plate_xy[1]), 0.0), 0.0),
        )
        avoid = [tuple(banana_xy), tuple(plate_xy), *map(tuple, self._banana_points(banana_xy, yaw))]
        return Layout(objects, sample_distractors(rng, distractors, avoid))

    def _banana_points(self, xy: np.ndarray, yaw: float) -> np.ndarray:
        return place_xy(self.banana.endpoints(), xy, yaw)

    def _gap(self, banana_xy: np.ndarray, yaw: float, plate_xy: np.ndarray) -> float:
        """Edge-to-edge xy distance between the banana (its capsules) and the plate."""
        pts = self._banana_points(banana_xy, yaw)
        segments = [(pts[0], pts[1]), (pts[2], pts[3]), (pts[0], pts[3])]  # the ends, and the middle
        nearest = min(_segment_point_distance(a, b, plate_xy) for a, b in segments)
        return nearest - self.banana.radius - self.plate.radius

    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        check_layout_objects(layout, OBJECTS, self.name)
        banana_at, plate_at = layout.placement(BANANA), layout.placement(PLATE)
        banana, plate = self.banana, self.plate

        def add(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            top = config.table.top_z
            p = spec.worldbody.add_body(name=PLATE, pos=[plate_at.pos[0], plate_at.pos[1], top + plate_at.pos[2]],
                                        quat=list(yaw_quat(plate_at.yaw)))
            p.add_freejoint(name=f"{PLATE}_free")
            p.add_geom(name=f"{PLATE}_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[plate.radius, plate.thickness / 2],
                       pos=[0.0, 0.0, plate.thickness / 2], mass=plate.mass, rgba=[0.95, 0.95, 0.92, 1.0],
                       friction=list(plate.friction), condim=config.contact_condim)
            b = spec.worldbody.add_body(name=BANANA, pos=[banana_at.pos[0], banana_at.pos[1], top + banana_at.pos[2]],
                                        quat=list(yaw_quat(banana_at.yaw)))
            b.add_freejoint(name=f"{BANANA}_free")
            segments = banana.segments()
            volumes = [np.pi * banana.radius**2 * (2 * half + 4 / 3 * banana.radius) for *_, half in segments]
            for (name, centre, yaw, half), volume in zip(segments, volumes):
                axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
                b.add_geom(name=f"{BANANA}_{name}", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[banana.radius, 0, 0],
                           fromto=[*(centre - half * axis), *(centre + half * axis)],
                           mass=banana.mass * volume / sum(volumes), rgba=[0.98, 0.85, 0.15, 1.0],
                           friction=list(banana.friction), condim=config.contact_condim)

        return [add]

    # ------------------------------------------------------------------ state

    def plate_top_centre(self, env: TaskEnv) -> np.ndarray:
        """(3,) centre of the plate's top face now, world frame."""
        pose = env.body_pose(PLATE)
        return pose[:3, 3] + pose[:3, 2] * self.plate.thickness

    def object_state(self, env: TaskEnv) -> np.ndarray:
        return rigid_object_state(env, BANANA, self.plate_top_centre(env))

    def is_success(self, env: TaskEnv) -> bool:
        banana = env.body_pose(BANANA)[:3, 3]
        plate = self.plate_top_centre(env)
        within = np.hypot(*(banana[:2] - plate[:2])) < self.plate.radius
        resting = -0.005 <= banana[2] - plate[2] <= self.max_rest_height
        return bool(within and resting and not touches_robot(env, BANANA))

    # ------------------------------------------------------------------ expert

    def grasp_pose(self, env: TaskEnv) -> np.ndarray:
        """(4, 4) TCP pose pinching the middle segment across its width, from above.

        The TCP x axis lies along the segment, so the fingers (closing along TCP y)
        squeeze it from both sides; the TCP sits at the capsule's axis height, where
        the finger pads (about +-9 mm around the TCP) meet the widest part.
        """
        pose = env.body_pose(BANANA)
        centre = pose[:3, 3] + pose[:3, 2] * self.banana.radius
        return top_down_pose(centre, body_yaw(pose))

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        grasp = self.grasp_pose(env)
        plate = self.plate_top_centre(env)

        def at(xy: np.ndarray, z: float) -> np.ndarray:
            pose = grasp.copy()
            pose[:3, 3] = [xy[0], xy[1], z]
            return pose

        g = grasp[:3, 3]
        place_z = plate[2] + self.release_gap + self.banana.radius
        return [
            Keyframe(at(g[:2], g[2] + 0.12), 0.0, 2.0),  # above the banana
            Keyframe(grasp, 0.0, 1.3),  # fingers down on both sides of the middle
            Keyframe(grasp, 1.0, 0.8),  # pinch
            Keyframe(at(g[:2], self.lift_z), 1.0, 1.2),  # lift
            Keyframe(at(plate[:2], self.lift_z), 1.0, 2.0),  # carry over the plate
            Keyframe(at(plate[:2], place_z), 1.0, 1.2),  # lower to just above it
            Keyframe(at(plate[:2], place_z), 0.0, 0.6),  # let go
            Keyframe(at(plate[:2], place_z + 0.12), 0.0, 1.0),  # retreat upward
        ]
