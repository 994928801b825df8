"""Picking and pushing loose blocks: boxes and standing cylinders of many sizes.

These two skills have no paper task whose machinery fits (the bear is grasped level
by its neck, the iron by its handle), so they have their own small task classes over
one shared object, `BlockTask`: a rigid free body (a box, or a cylinder standing on
its base) with its own size, mass, friction and colour.

- `PickBlock`: pinch the block from above across its narrow side, lift it
  `lift` (15 cm by default) and hold it. Success: its lowest point ends at least
  5 cm above the table.
- `PushBlock`: with the gripper closed and pointing down, the fingertips 1 cm above
  the table, come in behind the block (opposite the push direction) and push it
  `distance` along the direction, then back off and rise. Nothing grasps it.
  Success: it ends upright on the table, moved at least 60 % of `distance` along the
  direction.

Held out: their objects are compared with the paper's nearest ones (the bear for
picking, the iron for pushing) through the bounding-box signature (footprint length,
width, height), by the same rule as the other skills (`sim.skills`).

Conventions (`sim.task`): metres, kilograms, radians; world = robot base frame, z up;
table top at `SceneConfig().table.top_z`. `Placement.pos` is the centre of the
block's footprint on the table (z = 0: resting on it); yaw turns it about z. The
object state is the shared layout: the block's pose, the goal (the lifted or pushed
position of its centre), articulation 0.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Sequence

import mujoco
import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.distractors import sample_distractors
from demodiffusion_core.sim.scene import SceneAddition, SceneConfig, add_free_box
from demodiffusion_core.sim.skills.variant import COLOURS, DIRECTIONS, SkillVariant, cycle, pick
from demodiffusion_core.sim.task import Keyframe, Layout, Placement, Task, TaskEnv
from demodiffusion_core.sim.tasks.common import (
    body_yaw,
    check_layout_objects,
    check_sampling_args,
    grid_points,
    rigid_object_state,
    top_down_pose,
    yaw_quat,
)
from demodiffusion_core.sim.tasks.iron_right import IronRight
from demodiffusion_core.sim.tasks.pick_bear import PickBear

BLOCK = "block"
SHAPES = ("box", "cylinder")
#: ((x range), (y range)) where distractors may stand, and how far they keep from the
#: block and its path, metres (as the paper's sliding tasks do).
DISTRACTOR_REGION = ((0.30, 0.75), (-0.50, 0.50))
DISTRACTOR_CLEARANCE = 0.11
#: Half-thickness of the closed Panda fingers along the TCP x axis (URDF collision boxes).
FINGER_HALF_X = 0.011


@dataclass(frozen=True)
class BlockGeometry:
    """A loose block (metres, kilograms).

    Attributes:
        shape: "box" or "cylinder" (standing on its base; x = y = its diameter).
        size: (x, y, z) full size; a box is pinched across its y.
        mass: kilograms.
        friction: (sliding, torsional, rolling); against the table MuJoCo takes the
            larger of the two values (the table has 1.0).
        rgba: colour.
    """

    shape: str = "box"
    size: tuple[float, float, float] = (0.05, 0.05, 0.05)
    mass: float = 0.1
    friction: tuple[float, float, float] = (1.0, 0.01, 0.0001)
    rgba: tuple[float, float, float, float] = (0.8, 0.12, 0.12, 1.0)

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValidationError(f"shape: {self.shape!r}, expected one of {SHAPES}")
        if self.shape == "cylinder" and self.size[0] != self.size[1]:
            raise ValidationError(f"size: {self.size}, expected x = y (the diameter) for a cylinder")

    def half_extent(self, direction_local: np.ndarray) -> float:
        """How far the block reaches from its axis along a unit (2,) direction in its own frame."""
        if self.shape == "cylinder":
            return self.size[0] / 2
        return float(abs(direction_local[0]) * self.size[0] / 2 + abs(direction_local[1]) * self.size[1] / 2)


def lowest_point(geometry: BlockGeometry, pose: np.ndarray) -> float:
    """World z of the block's lowest surface point for its body pose (4, 4) (origin at its centre)."""
    half = np.asarray(geometry.size) / 2
    up = abs(pose[2, 2])
    if geometry.shape == "cylinder":
        return float(pose[2, 3] - half[2] * up - half[0] * np.sqrt(max(0.0, 1.0 - up**2)))
    return float(pose[2, 3] - np.abs(pose[2, :3]) @ half)


class BlockTask(SkillVariant, Task):
    """What picking and pushing share: one block, its layout, scene and state.

    Attributes (instance): geometry, nominal_xy (the block's footprint centre),
    region_half (placement half-size at spread 1), yaw_half (yaw half-range at
    spread 1), and the class's `paper_neighbour` (the held-out paper task the block
    is compared with).
    """

    paper_neighbour: ClassVar[type[Task]]
    episode_seconds: ClassVar[float] = 10.0
    region_half: ClassVar[float] = 0.04
    yaw_half: ClassVar[float] = 0.4
    max_tilt: ClassVar[float] = np.deg2rad(20.0)

    def __init__(self, name: str, prompt: str, success_rule: str, geometry: BlockGeometry, *,
                 nominal_xy: tuple[float, float]) -> None:
        self._set_identity(name, prompt, success_rule)
        self.geometry = geometry
        self.nominal_xy = nominal_xy

    @classmethod
    def paper_task(cls) -> Task:
        return cls.paper_neighbour()

    def goal_offset(self) -> np.ndarray:
        """(3,) goal minus start of the block's centre."""
        raise NotImplementedError

    def nominal_layout(self) -> Layout:
        return Layout((Placement(BLOCK, (*self.nominal_xy, 0.0), 0.0),))

    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        check_sampling_args(spread, distractors, max_spread=4.0)
        xy = np.asarray(self.nominal_xy) + rng.uniform(-1.0, 1.0, 2) * self.region_half * spread
        yaw = float(rng.uniform(-1.0, 1.0) * self.yaw_half * spread)
        block = Placement(BLOCK, (float(xy[0]), float(xy[1]), 0.0), yaw)
        return Layout((block,), sample_distractors(rng, distractors, self._keep_clear(xy),
                                                   clearance=DISTRACTOR_CLEARANCE, region=DISTRACTOR_REGION))

    def _keep_clear(self, xy: np.ndarray) -> list[tuple[float, float]]:
        """Points (4 cm grid) over the block, the hand's way in and the block's path."""
        reach = np.hypot(*self.geometry.size[:2]) / 2 + 0.06
        end = xy + self.goal_offset()[:2]
        lo, hi = np.minimum(xy, end) - reach, np.maximum(xy, end) + reach
        return grid_points(lo, hi)

    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        check_layout_objects(layout, (BLOCK,), self.name)
        at = layout.placement(BLOCK)
        g = self.geometry

        def add(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            pos = (at.pos[0], at.pos[1], config.table.top_z + at.pos[2] + g.size[2] / 2)
            if g.shape == "box":
                add_free_box(spec, BLOCK, g.size, pos, mass=g.mass, quat_wxyz=yaw_quat(at.yaw), rgba=g.rgba,
                             friction=g.friction, condim=config.contact_condim)
                return
            body = spec.worldbody.add_body(name=BLOCK, pos=list(pos), quat=list(yaw_quat(at.yaw)))
            body.add_freejoint(name=f"{BLOCK}_free")
            body.add_geom(name=f"{BLOCK}_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[g.size[0] / 2, g.size[2] / 2, 0],
                          mass=g.mass, rgba=list(g.rgba), friction=list(g.friction), condim=config.contact_condim)

        return [add]

    def start_position(self, env: TaskEnv) -> np.ndarray:
        """(3,) the block's centre at the start of the episode, world frame."""
        p = env.layout.placement(BLOCK).pos
        return np.array([p[0], p[1], env.scene_config.table.top_z + p[2] + self.geometry.size[2] / 2])

    def object_state(self, env: TaskEnv) -> np.ndarray:
        return rigid_object_state(env, BLOCK, self.start_position(env) + self.goal_offset())

    @classmethod
    def signatures(cls, task: Task) -> dict[str, tuple[float, ...]]:
        if isinstance(task, BlockTask):
            return {"object": tuple(task.geometry.size)}
        if isinstance(task, PickBear):
            # bounding box of the sitting bear (pick_bear.py's parts): from the torso's
            # back to the legs' tips (at 5 cm + a 1.5 cm capsule radius), across the
            # arms (at 4.4 cm + 1.1 cm), from the table to the ears' tops (3 cm above the head's axis)
            g = task.geometry
            return {"object": (g.torso_radius + 0.065, 2 * 0.055, g.head_z + 0.03)}
        if isinstance(task, IronRight):
            g = task.geometry
            return {"object": (g.base[0], g.base[1], g.base[2] + g.handle[2])}
        raise TypeError(f"{type(task).__name__}: no block signature")


class PickBlock(BlockTask):
    """Pinch a block from above and lift it."""

    skill = "pick"
    paper_neighbour = PickBear
    lift: ClassVar[float] = 0.15
    success_height: ClassVar[float] = 0.05
    #: The TCP sits this far below the block's top (at most half its height).
    grip_depth: ClassVar[float] = 0.02

    def goal_offset(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.lift])

    def is_success(self, env: TaskEnv) -> bool:
        return lowest_point(self.geometry, env.body_pose(BLOCK)) - env.scene_config.table.top_z >= self.success_height

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        pose = env.body_pose(BLOCK)
        top = pose[:3, 3] + np.array([0.0, 0.0, self.geometry.size[2] / 2])
        depth = min(self.grip_depth, self.geometry.size[2] / 2)
        grasp = top_down_pose(top - np.array([0.0, 0.0, depth]), body_yaw(pose))

        def up(dz: float) -> np.ndarray:
            moved = grasp.copy()
            moved[2, 3] += dz
            return moved

        return [
            Keyframe(up(0.12), 0.0, 2.0),  # above the block
            Keyframe(grasp, 0.0, 1.5),  # fingers down on both sides of it
            Keyframe(grasp, 1.0, 0.8),  # pinch
            Keyframe(up(self.lift), 1.0, 1.8),  # lift
            Keyframe(up(self.lift), 1.0, 0.8),  # hold
        ]


class PushBlock(BlockTask):
    """Push a block along a direction with the closed fingers, without grasping it."""

    skill = "push"
    paper_neighbour = IronRight
    #: TCP height above the table while pushing (the fingertips reach 9.5 mm below it).
    push_height: ClassVar[float] = 0.02
    #: Gap between the fingers and the block before the push, m; push speed, m/s.
    approach_gap: ClassVar[float] = 0.03
    push_speed: ClassVar[float] = 0.08

    def __init__(self, name: str, prompt: str, success_rule: str, geometry: BlockGeometry, *,
                 nominal_xy: tuple[float, float], direction: tuple[float, float, float], distance: float) -> None:
        super().__init__(name, prompt, success_rule, geometry, nominal_xy=nominal_xy)
        self.direction = direction
        self.distance = distance

    def goal_offset(self) -> np.ndarray:
        return self.distance * np.asarray(self.direction)

    def is_success(self, env: TaskEnv) -> bool:
        pose = env.body_pose(BLOCK)
        moved = float((pose[:3, 3] - self.start_position(env)) @ np.asarray(self.direction))
        upright = abs(pose[2, 2]) >= np.cos(self.max_tilt)  # either end up
        resting = abs(lowest_point(self.geometry, pose) - env.scene_config.table.top_z) < 0.01
        return bool(moved >= 0.6 * self.distance and upright and resting)

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        pose = env.body_pose(BLOCK)
        d = np.asarray(self.direction, float)
        local = pose[:2, :2].T @ d[:2]
        reach = self.geometry.half_extent(local / np.linalg.norm(local))
        centre = pose[:3, 3].copy()
        centre[2] = env.scene_config.table.top_z + self.push_height
        # TCP x along the push (or against it: top_down_pose may wrap the yaw by a half
        # turn, and the closed fingers are symmetric): their face is FINGER_HALF_X ahead.
        start = top_down_pose(centre - (reach + FINGER_HALF_X + self.approach_gap) * d, float(np.arctan2(d[1], d[0])))

        def at(offset: float, dz: float = 0.0) -> np.ndarray:
            moved = start.copy()
            moved[:3, 3] += offset * d + np.array([0.0, 0.0, dz])
            return moved

        travel = self.approach_gap + self.distance
        return [
            Keyframe(at(0.0, 0.12), 1.0, 2.0),  # above the start, closing the fingers
            Keyframe(at(0.0), 1.0, 1.2),  # down behind the block
            Keyframe(at(travel), 1.0, max(1.0, travel / self.push_speed)),  # push
            Keyframe(at(travel - 0.04, 0.10), 1.0, 1.0),  # back off and rise
        ]


#: Block kinds: name -> (shape, (x range), (y range), (z range), (mass range)); a box's
#: y is its narrow side (the pinch spans at most 8 cm).
PICK_KINDS: dict[str, tuple] = {
    "block": ("box", (0.05, 0.08), (0.035, 0.05), (0.04, 0.07), (0.05, 0.2)),
    "cube": ("box", (0.04, 0.055), None, None, (0.04, 0.15)),
    "can": ("cylinder", (0.045, 0.06), None, (0.06, 0.09), (0.08, 0.2)),
    "brick": ("box", (0.08, 0.10), (0.04, 0.05), (0.03, 0.045), (0.1, 0.25)),
}
PUSH_KINDS: dict[str, tuple] = {
    "block": ("box", (0.05, 0.08), (0.04, 0.06), (0.04, 0.06), (0.05, 0.2)),
    "cube": ("box", (0.04, 0.06), None, None, (0.04, 0.15)),
    "puck": ("cylinder", (0.06, 0.08), None, (0.025, 0.035), (0.05, 0.12)),
    "box": ("box", (0.08, 0.11), (0.06, 0.09), (0.04, 0.06), (0.08, 0.2)),
}
PICK_PROMPTS = ("pick up the {colour} {obj}", "lift the {obj}", "grab the {colour} {obj} and lift it",
                "pick the {obj} up off the desk")
PUSH_PROMPTS = ("push the {colour} {obj} to the {direction}", "push the {obj} {word}",
                "nudge the {colour} {obj} {word}", "slide the {obj} {word} without picking it up")
PUSH_WORDS = {"left": "to the left", "right": "to the right", "forward": "away from you"}


def _block_geometry(rng: np.random.Generator, kind: tuple) -> BlockGeometry:
    shape, xr, yr, zr, mr = kind
    x = rng.uniform(*xr)
    y = x if yr is None or shape == "cylinder" else rng.uniform(*yr)
    z = x if zr is None else rng.uniform(*zr)
    return BlockGeometry(shape=shape, size=(float(x), float(y), float(z)), mass=float(rng.uniform(*mr)),
                         rgba=COLOURS[pick(rng, COLOURS)])


def _colour_name(geometry: BlockGeometry) -> str:
    return next(name for name, rgba in COLOURS.items() if rgba == geometry.rgba)


def sample_pick(rng: np.random.Generator, index: int) -> PickBlock:
    obj = cycle(PICK_KINDS, index)
    geometry = _block_geometry(rng, PICK_KINDS[obj])
    xy = (float(rng.uniform(0.42, 0.58)), float(rng.uniform(-0.18, 0.18)))
    prompt = pick(rng, PICK_PROMPTS).format(colour=_colour_name(geometry), obj=obj)
    return PickBlock(f"pick_{obj}_{index:02d}", prompt, "at the end the object's lowest point is at least 5 cm above "
                     "the table top", geometry, nominal_xy=xy)


def sample_push(rng: np.random.Generator, index: int) -> PushBlock:
    obj = cycle(PUSH_KINDS, index)
    geometry = _block_geometry(rng, PUSH_KINDS[obj])
    direction = cycle(PUSH_WORDS, index)
    vec = np.asarray(DIRECTIONS[direction])
    distance = float(rng.uniform(0.12, 0.18))
    start = np.array([0.50, 0.0]) - vec[:2] * rng.uniform(0.04, 0.08) + rng.uniform(-0.03, 0.03, 2)
    prompt = pick(rng, PUSH_PROMPTS).format(colour=_colour_name(geometry), obj=obj, direction=direction,
                                            word=PUSH_WORDS[direction])
    return PushBlock(f"push_{obj}_{index:02d}", prompt, f"at the end the object stands upright on the table, moved at "
                     f"least {0.6 * distance * 100:.0f} cm in the asked direction", geometry,
                     nominal_xy=(float(start[0]), float(start[1])), direction=tuple(float(v) for v in vec),
                     distance=distance)
