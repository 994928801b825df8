"""How a person does the generalist family's skills with their hand (`sim.skills`).

Most skill variants reuse a paper task's machinery (`skills.variant`), and a person
does them the way they do that paper task (`sim.human_strategies`): fingertips pulling
a chest's lid down as a laptop's, a flat hand pushing a cabinet door shut as the
microwave's, fingers hooked over a crate's wall as over the basket's, a palm on a
sponge as on the tissue, a rim pinch carrying a mug as the bowl, a clamp on a
toolbox's handle sliding it as the iron. Each of those strategies reads the variant's
own geometry, direction and distance. The two block skills have no paper task behind
them, so they get their own strategies here:

- pick: a thumb-index pinch across the block's narrow side from above, the wrist
  behind it (toward the person) at 30 degrees from vertical, as the banana's pinch;
  the block is lifted by the task's `lift` and held there.
- push: the pads of the index, middle and ring fingertips on the middle of the
  block's back face (the side away from the push direction), the fingers pointing
  down and forward at 45 degrees, the hand relaxed; the block is pushed the task's
  `distance` along the table, then the hand backs off and lifts. A person pushing a
  small object along a table uses the fingertips, not a closed fist.

Nothing here reads the expert plan or the gripper. Frames and units as in
`sim.human_strategies`: world = robot base frame, z up, metres, radians.
"""
from __future__ import annotations

from typing import ClassVar

import numpy as np

from demodiffusion_core.sim.human_strategies import (
    APPROACH_S,
    PINCH,
    RELAXED,
    BowlOnStoveHuman,
    CloseLaptopHuman,
    CloseMicrowaveHuman,
    DragBasketHuman,
    HandPlanBuilder,
    HumanStrategy,
    IronRightHuman,
    PickPlaceHuman,
    WipeTableHuman,
    frame_from,
)
from demodiffusion_core.sim.skills.blocks import BLOCK
from demodiffusion_core.sim.task import Task, TaskEnv


class PickBlockHuman(PickPlaceHuman):
    """A thumb-index pinch across the block from above, lifting and holding it."""

    task_name = "pick"
    flexion = PINCH
    description = ("thumb-index pinch across the block's narrow side from above, the pads 2.5 cm below its top "
                   "(at most half its height), the wrist behind it (toward the person) at 30 deg from vertical; "
                   "lifting it by the task's lift and holding it there")
    tilt_rad: ClassVar[float] = float(np.radians(30.0))
    #: How deep below the top the pads hold the block (a fingertip pad is 1.5-2 cm long).
    grip_depth_m: ClassVar[float] = 0.025
    hold_s: ClassVar[float] = 1.0

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        pose = env.body_pose(BLOCK)
        size = task.geometry.size
        top = pose[:3, 3] + np.array([0.0, 0.0, size[2] / 2])
        grasp = top - np.array([0.0, 0.0, min(self.grip_depth_m, size[2] / 2)])
        approach = np.array([np.sin(self.tilt_rad), 0.0, -np.cos(self.tilt_rad)])
        self.pinch(b, grasp, pose[:3, 1], approach, size[1], np.zeros(3), lift=float(task.lift), hold_s=self.hold_s)


class PushBlockHuman(HumanStrategy):
    """Fingertip pads on the block's back face, pushing it along the table."""

    task_name = "push"
    hand_point = "finger_pads"
    flexion = RELAXED
    description = ("relaxed hand, fingers pointing down and forward at 45 deg, the index/middle/ring pads on "
                   "the middle of the block's back face (opposite the push direction); pushing it the task's "
                   "distance along the table, then backing off and lifting")
    pitch_rad: ClassVar[float] = float(np.radians(45.0))
    closure: ClassVar[float] = 0.3

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        pose = env.body_pose(BLOCK)
        d = np.asarray(task.direction, float)
        local = pose[:2, :2].T @ d[:2]
        reach = task.geometry.half_extent(local / np.linalg.norm(local))
        contact = pose[:3, 3] - reach * d  # the back face's middle (the block's centre is at half its height)
        down = np.array([0.0, 0.0, -1.0])
        forward = np.cos(self.pitch_rad) * down + np.sin(self.pitch_rad) * d
        palmar = d - (d @ forward) * forward  # the pads face the push direction
        R = frame_from(forward, palmar)
        up = -down
        b.place(R, contact - 0.05 * d + 0.08 * up, self.closure, 0.5, contact=False)
        b.place(R, contact, self.closure, APPROACH_S)
        b.place(R, contact + float(task.distance) * d, self.closure, 0.5)
        b.place(R, contact + (float(task.distance) - 0.04) * d + 0.10 * up, self.closure, 0.5, contact=False)


#: Skill name (`sim.skills.SKILL_SAMPLERS`) -> the person's strategy for its variants.
SKILL_STRATEGIES: dict[str, type[HumanStrategy]] = {
    "close_lid": CloseLaptopHuman,
    "close_door": CloseMicrowaveHuman,
    "drag": DragBasketHuman,
    "wipe": WipeTableHuman,
    "place": BowlOnStoveHuman,
    "slide": IronRightHuman,
    "pick": PickBlockHuman,
    "push": PushBlockHuman,
}
