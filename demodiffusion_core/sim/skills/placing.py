"""Placing one object on another: mugs, cups, pots and jars onto trays, mats and boards.

`PlaceVessel` reuses the bowl task's rim pinch, carry and release
(`sim.tasks.bowl_on_stove`) with vessels of other radii and heights and flat targets
(fixed boxes) of other sizes, on the robot's right or left.

Units: metres, kilograms. The object state keeps the paper tasks' layout
(`sim.task.OBJECT_STATE_DIM`): the vessel's pose, the target's top centre, 0.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.sim.skills.variant import COLOURS, SkillVariant, cycle, pick
from demodiffusion_core.sim.tasks.bowl_on_stove import BowlGeometry, BowlOnStove, StoveGeometry

#: Vessels: name -> ((outer radius), (height), (mass)) ranges, metres and kg.
VESSEL_KINDS: dict[str, tuple[tuple[float, float], ...]] = {
    "mug": ((0.038, 0.045), (0.08, 0.10), (0.12, 0.25)),
    "cup": ((0.035, 0.042), (0.06, 0.075), (0.08, 0.15)),
    "pot": ((0.072, 0.08), (0.07, 0.085), (0.25, 0.4)),
    "jar": ((0.035, 0.045), (0.10, 0.12), (0.15, 0.3)),
}
#: Flat targets: name -> ((size x), (size y), (thickness)) ranges, metres.
TARGET_KINDS: dict[str, tuple[tuple[float, float], ...]] = {
    "tray": ((0.26, 0.32), (0.18, 0.22), (0.012, 0.02)),
    "mat": ((0.16, 0.20), (0.16, 0.20), (0.004, 0.008)),
    "board": ((0.30, 0.36), (0.16, 0.20), (0.02, 0.03)),
    "coaster": ((0.11, 0.13), (0.11, 0.13), (0.006, 0.01)),
}
PLACE_PROMPTS = ("put the {colour} {obj} on the {target}", "place the {obj} on the {target_colour} {target}",
                 "move the {obj} onto the {target}", "set the {colour} {obj} down on the {target}")


class PlaceVessel(SkillVariant, BowlOnStove):
    """Pick a vessel up by its rim and put it down on a flat target."""

    skill = "place"

    def __init__(self, name: str, prompt: str, vessel: BowlGeometry, target: StoveGeometry, *,
                 nominal_vessel: tuple[float, float], nominal_target: tuple[float, float]) -> None:
        self._set_identity(name, prompt, "at the end the vessel stands upright on the target: its centre over the "
                           "target's top, its bottom within 1.5 cm above it, and no robot geom touches it")
        self.bowl = vessel
        self.stove = target
        self.nominal_bowl = nominal_vessel
        self.nominal_stove = nominal_target

    @classmethod
    def signatures(cls, task: BowlOnStove) -> dict[str, tuple[float, ...]]:
        return {"vessel": (task.bowl.radius, task.bowl.height), "target": tuple(task.stove.size)}


def sample_place(rng: np.random.Generator, index: int) -> PlaceVessel:
    obj, target = cycle(VESSEL_KINDS, index), cycle(TARGET_KINDS, index + index // len(VESSEL_KINDS))
    (r0, r1), (h0, h1), (m0, m1) = VESSEL_KINDS[obj]
    colour, target_colour = pick(rng, COLOURS), pick(rng, COLOURS)
    vessel = BowlGeometry(radius=rng.uniform(r0, r1), wall=rng.uniform(0.006, 0.009), height=rng.uniform(h0, h1),
                          mass=rng.uniform(m0, m1), rgba=COLOURS[colour])
    sizes = TARGET_KINDS[target]
    pad = StoveGeometry(size=tuple(float(rng.uniform(*s)) for s in sizes), rgba=COLOURS[target_colour])
    side = cycle((-1.0, 1.0), index)  # target on the robot's right (-y) or left (+y)
    nominal_vessel = (float(rng.uniform(0.48, 0.56)), float(-side * rng.uniform(0.06, 0.12)))
    nominal_target = (float(rng.uniform(0.46, 0.54)), float(side * rng.uniform(0.18, 0.24)))
    prompt = pick(rng, PLACE_PROMPTS).format(colour=colour, obj=obj, target=target, target_colour=target_colour)
    return PlaceVessel(f"place_{obj}_on_{target}_{index:02d}", prompt, vessel, pad,
                       nominal_vessel=nominal_vessel, nominal_target=nominal_target)
