"""Wipe the table: pinch the tissue and wipe it across the table in one stroke.

The paper's task: "pinch/poke the given tissue and wipe the table. The episode is
considered successful if the robot pinches/pokes the tissue and performs one stroke
to any side of the table without missing it." Prompt: "wipe the table".

Simulated analogue. The tissue is a folded paper tissue: a thin, light free body
(9 x 5 x 1 cm, 8 g) lying flat on the table, with the table's friction (1.0) against
it, so it only moves while something drags it. The expert pinches it across its
short side with the fingertips just above the table and drags it 20 cm to the
robot's right in one stroke, keeping it on the table, then lets go and lifts.

Success is computed from the final state (the Task keeps no per-episode state): the
tissue lies flat on the table (either face up: a tissue has no top), inside the
table's edges, and its centre has moved at least `success_distance` (10 cm) in the
table plane, in any direction ("one stroke to any side"), from where it started.
Nothing else in the scene pushes the tissue (distractors are kept off its path), so
such a displacement means the gripper caught it and wiped; a miss leaves it where it
was. The check cannot tell one long stroke from several short ones.

Directions. "Right" is the robot's right, looking along +x from its base: the world
-y direction (world frame = robot base frame, z up; table top at
`SceneConfig().table.top_z`).

Placement convention: the tissue's `Placement.pos` is the centre of its footprint at
the table surface (z = 0: lying on the table top); yaw turns it about z. Its body
origin is the tissue's centre, half its thickness above that.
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
    body_yaw,
    check_layout_objects,
    check_sampling_args,
    grid_points,
    placement_position,
    rigid_object_state,
    top_down_pose,
    yaw_quat,
)

TISSUE = "tissue"
#: ((x range), (y range)) where distractors may stand, metres: wider than the
#: distractor module's default, because this task keeps a whole path clear.
DISTRACTOR_REGION = ((0.30, 0.75), (-0.50, 0.50))
#: Distractors keep this far (x, y) from each point of the kept-clear grid and from
#: each other, metres.
DISTRACTOR_CLEARANCE = 0.11


@dataclass(frozen=True)
class TissueGeometry:
    """The folded tissue (metres, kilograms). The body origin is its centre.

    Attributes:
        size: (x, y, z) full size; the fingers pinch across y.
        mass: kilograms.
        friction: (sliding, torsional, rolling); against the table MuJoCo takes the
            larger of the two geoms' values (the table has 1.0).
        rgba: colour (RGBA in [0, 1]).
    """

    size: tuple[float, float, float] = (0.09, 0.05, 0.01)
    mass: float = 0.008
    friction: tuple[float, float, float] = (1.0, 0.01, 0.0001)
    rgba: tuple[float, float, float, float] = (0.97, 0.97, 0.95, 1.0)


#: Largest placement spread accepted: beyond it the region leaves the arm's reach.
MAX_SPREAD = 4.0


class WipeTable(Task):
    """Pinch the tissue and wipe it across the table in one stroke.

    Class attributes (metres, radians, seconds):
        nominal_xy: the tissue's footprint centre in the demo scene.
        region_half, yaw_half: placement region half-size (x and y) and yaw
            half-range at spread 1 (like the paper's taped area).
        stroke: the expert's stroke, 20 cm toward the robot's right (-y); the goal
            position is the start plus this.
        success_distance: in-plane displacement that counts as a stroke.
        pinch_height: TCP height above the table while pinching: the fingertips
            (9.5 mm beyond the TCP) then clear the table by 2.5 mm.
        max_tilt: the tissue must end lying flat, either face up: its z axis within
            this of vertical (up or down).
    """

    name: ClassVar[str] = "wipe_table"
    prompt: ClassVar[str] = "wipe the table"
    success_rule: ClassVar[str] = (
        "at the end the tissue lies flat on the table (either face up) and its centre has moved at "
        "least 10 cm across the table (any direction) from where it started"
    )
    episode_seconds: ClassVar[float] = 15.0

    geometry: ClassVar[TissueGeometry] = TissueGeometry()
    nominal_xy: ClassVar[tuple[float, float]] = (0.50, 0.08)
    region_half: ClassVar[float] = 0.05
    yaw_half: ClassVar[float] = 0.3
    stroke: ClassVar[tuple[float, float, float]] = (0.0, -0.20, 0.0)
    success_distance: ClassVar[float] = 0.10
    pinch_height: ClassVar[float] = 0.012
    max_tilt: ClassVar[float] = np.deg2rad(20.0)

    # ------------------------------------------------------------------ layout

    def nominal_layout(self) -> Layout:
        return Layout((Placement(TISSUE, (*self.nominal_xy, 0.0), 0.0),))

    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        check_sampling_args(spread, distractors, max_spread=MAX_SPREAD)
        xy = np.asarray(self.nominal_xy) + rng.uniform(-1.0, 1.0, 2) * self.region_half * spread
        yaw = float(rng.uniform(-1.0, 1.0) * self.yaw_half * spread)
        tissue = Placement(TISSUE, (float(xy[0]), float(xy[1]), 0.0), yaw)
        placed = sample_distractors(
            rng, distractors, self._keep_clear(xy), clearance=DISTRACTOR_CLEARANCE, region=DISTRACTOR_REGION
        )
        return Layout((tissue,), placed)

    def _keep_clear(self, xy: np.ndarray) -> list[tuple[float, float]]:
        """Points (4 cm grid) covering the tissue swept along the stroke: distractors
        keep 11 cm from each, so none sits on the tissue or in the stroke's way."""
        reach = np.hypot(*self.geometry.size[:2]) / 2
        end = xy + np.asarray(self.stroke[:2])
        lo, hi = np.minimum(xy, end) - reach, np.maximum(xy, end) + reach
        return grid_points(lo, hi)

    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        check_layout_objects(layout, (TISSUE,), self.name)
        placement = layout.placement(TISSUE)
        g = self.geometry

        def add(spec: mujoco.MjSpec, config: SceneConfig) -> None:
            pos = (placement.pos[0], placement.pos[1], config.table.top_z + placement.pos[2] + g.size[2] / 2)
            add_free_box(
                spec, TISSUE, g.size, pos, mass=g.mass, quat_wxyz=yaw_quat(placement.yaw),
                rgba=g.rgba, friction=g.friction, condim=config.contact_condim,
            )

        return [add]

    # ------------------------------------------------------------------ state

    def start_position(self, env: TaskEnv) -> np.ndarray:
        """(3,) the tissue's centre (its body origin) at the start of the episode, world frame."""
        pos = placement_position(env, TISSUE)
        pos[2] += self.geometry.size[2] / 2
        return pos

    def goal_position(self, env: TaskEnv) -> np.ndarray:
        """(3,) the end of the expert's stroke: 20 cm to the right of the start."""
        return self.start_position(env) + np.asarray(self.stroke)

    def object_state(self, env: TaskEnv) -> np.ndarray:
        return rigid_object_state(env, TISSUE, self.goal_position(env))

    def wiped_distance(self, env: TaskEnv) -> float:
        """In-plane distance (metres) the tissue has moved from its start."""
        return float(np.linalg.norm((env.body_pose(TISSUE)[:3, 3] - self.start_position(env))[:2]))

    def is_success(self, env: TaskEnv) -> bool:
        pose = env.body_pose(TISSUE)
        flat = abs(pose[2, 2]) >= np.cos(self.max_tilt)  # either face up: a tissue has no top
        lying_z = env.scene_config.table.top_z + self.geometry.size[2] / 2
        on_table = abs(pose[2, 3] - lying_z) < 0.01
        table = env.scene_config.table
        inside = all(
            abs(pose[i, 3] - table.center_xy[i]) < table.size_xy[i] / 2 for i in range(2)
        )
        return bool(flat and on_table and inside and self.wiped_distance(env) >= self.success_distance)

    # ------------------------------------------------------------------ expert

    def grasp_pose(self, env: TaskEnv) -> np.ndarray:
        """(4, 4) TCP pose pinching the tissue's middle across its short side (its y),
        `pinch_height` above the table."""
        pose = env.body_pose(TISSUE)
        yaw = body_yaw(pose)
        pos = pose[:3, 3].copy()
        pos[2] = env.scene_config.table.top_z + self.pinch_height
        return top_down_pose(pos, yaw)

    def expert_plan(self, env: TaskEnv) -> list[Keyframe]:
        grasp = self.grasp_pose(env)
        stroke = np.asarray(self.stroke)

        def moved(dz: float = 0.0, wiped: bool = False) -> np.ndarray:
            pose = grasp.copy()
            pose[:3, 3] += np.array([0.0, 0.0, dz]) + (stroke if wiped else 0.0)
            return pose

        return [
            Keyframe(moved(dz=0.12), 0.0, 2.0),  # above the tissue
            Keyframe(moved(), 0.0, 1.5),  # fingertips down on either side of it
            Keyframe(moved(), 1.0, 0.8),  # pinch
            Keyframe(moved(wiped=True), 1.0, 2.5),  # one stroke to the right, on the table
            Keyframe(moved(wiped=True), 0.0, 0.6),  # let go
            Keyframe(moved(dz=0.12, wiped=True), 0.0, 1.2),  # lift clear
        ]
