"""Closing hinged things: lids on a horizontal hinge, doors on a vertical hinge.

`CloseLid` reuses the laptop task's hinge, state and lid-sweeping expert
(`sim.tasks.close_laptop`) with chests, boxes, cases and trunks: a static base box of
another size (all far taller than a laptop's 1.8 cm base) and a lid of its own
length, thickness, mass and hinge friction. `CloseDoor` reuses the microwave task's
(`sim.tasks.close_microwave`) with cabinets, cupboards, safes and lockers: bodies of
other sizes whose door covers (nearly) the whole front, hinged on the body's left or
right edge (`MicrowaveGeometry.hinge_side`).

Units: metres, kilograms, newton metres, radians. The object state keeps the paper
tasks' layout (`sim.task.OBJECT_STATE_DIM`): the lid's top edge (or the door's
handle), the lid's (door's) orientation, the base (body) position, the hinge angle.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.sim.skills.variant import COLOURS, SkillVariant, cycle, pick
from demodiffusion_core.sim.tasks.close_laptop import CloseLaptop, LaptopGeometry
from demodiffusion_core.sim.tasks.close_microwave import CloseMicrowave, MicrowaveGeometry

GRAVITY = 9.81

#: Lid containers: name -> ((depth), (width), (height)) ranges of the base, metres.
LID_KINDS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "chest": ((0.16, 0.22), (0.24, 0.32), (0.09, 0.13)),
    "box": ((0.13, 0.18), (0.15, 0.24), (0.05, 0.09)),
    "case": ((0.16, 0.22), (0.26, 0.34), (0.035, 0.05)),
    "trunk": ((0.18, 0.22), (0.28, 0.34), (0.06, 0.10)),
}
LID_PROMPTS = ("close the {colour} {obj}", "shut the lid of the {obj}", "close the lid of the {colour} {obj}",
               "put the lid of the {obj} down")

#: Door furniture: name -> ((depth), (width), (height), (side strip width)) ranges, metres.
DOOR_KINDS: dict[str, tuple[tuple[float, float], ...]] = {
    "cabinet": ((0.22, 0.28), (0.24, 0.30), (0.30, 0.34), (0.02, 0.03)),
    "cupboard": ((0.24, 0.30), (0.30, 0.34), (0.30, 0.34), (0.02, 0.03)),
    "safe": ((0.20, 0.24), (0.18, 0.22), (0.18, 0.22), (0.02, 0.025)),
    "locker": ((0.20, 0.26), (0.20, 0.24), (0.32, 0.36), (0.02, 0.03)),
}
DOOR_PROMPTS = ("close the {colour} {obj} door", "shut the {obj} door", "close the {obj}",
                "push the door of the {obj} shut")


class CloseLid(SkillVariant, CloseLaptop):
    """Close a lid on a horizontal hinge (a chest, box, case or trunk)."""

    skill = "close_lid"

    def __init__(self, name: str, prompt: str, geometry: LaptopGeometry, *, nominal_xy: tuple[float, float],
                 nominal_angle: float, nominal_yaw: float = 0.0) -> None:
        super().__init__(geometry)
        self._set_identity(name, prompt, "the lid's hinge angle is below 10 degrees at the end of the episode")
        self.nominal_xy = nominal_xy
        self.nominal_angle = nominal_angle
        self.nominal_yaw = nominal_yaw
        hinge_reach = 0.66 - geometry.base_size[0] / 2  # base centre x that puts the hinge at 0.66 m
        self.reachable_x = (0.38, hinge_reach)

    @classmethod
    def signatures(cls, task: CloseLaptop) -> dict[str, tuple[float, ...]]:
        g = task.geometry
        return {"container": (*g.base_size, g.lid_length)}


def sample_close_lid(rng: np.random.Generator, index: int) -> CloseLid:
    obj = cycle(LID_KINDS, index)
    (d0, d1), (w0, w1), (h0, h1) = LID_KINDS[obj]
    depth, width, height = rng.uniform(d0, d1), rng.uniform(w0, w1), rng.uniform(h0, h1)
    lid_length = depth * rng.uniform(0.93, 1.0)
    lid_mass = rng.uniform(0.15, 0.45)
    gravity_torque = lid_mass * GRAVITY * lid_length / 2  # lid horizontal: the largest
    colour, lid_colour = pick(rng, COLOURS), pick(rng, COLOURS)
    geometry = LaptopGeometry(
        base_size=(depth, width, height), lid_length=lid_length, lid_thickness=rng.uniform(0.008, 0.014),
        lid_mass=lid_mass, hinge_friction=gravity_torque * rng.uniform(1.3, 1.8),
        hinge_damping=rng.uniform(0.03, 0.08), base_rgba=COLOURS[colour], lid_rgba=COLOURS[lid_colour],
    )
    hinge_x = rng.uniform(0.57, 0.62)
    xy = (float(hinge_x - depth / 2), float(rng.uniform(-0.12, 0.12)))
    prompt = pick(rng, LID_PROMPTS).format(colour=colour, obj=obj)
    angle = float(np.radians(rng.uniform(85.0, 108.0)))
    # turned toward the robot by up to 30 degrees, about the hinge's centre
    yaw = float(np.radians(rng.uniform(-30.0, 30.0)))
    hinge = np.array([xy[0] + depth / 2, xy[1]])
    centre = hinge - depth / 2 * np.array([np.cos(yaw), np.sin(yaw)])
    return CloseLid(f"close_{obj}_{index:02d}", prompt, geometry, nominal_xy=(float(centre[0]), float(centre[1])),
                    nominal_angle=angle, nominal_yaw=yaw)


class CloseDoor(SkillVariant, CloseMicrowave):
    """Close a door on a vertical hinge (a cabinet, cupboard, safe or locker)."""

    skill = "close_door"

    def __init__(self, name: str, prompt: str, geometry: MicrowaveGeometry, *, nominal_xy: tuple[float, float],
                 nominal_angle: float) -> None:
        super().__init__(geometry)
        self._set_identity(name, prompt, "the door is shut at the end of the episode: its handle side within 1 cm "
                           "of the body's front face")
        self.nominal_xy = nominal_xy
        self.nominal_angle = nominal_angle
        self.reachable_x = (nominal_xy[0] - 0.06, nominal_xy[0] + 0.06)
        self.reachable_y = (nominal_xy[1] - 0.08, nominal_xy[1] + 0.08)

    @classmethod
    def signatures(cls, task: CloseMicrowave) -> dict[str, tuple[float, ...]]:
        g = task.geometry
        return {"furniture": (*g.body_size, g.door_width)}


def sample_close_door(rng: np.random.Generator, index: int) -> CloseDoor:
    obj = cycle(DOOR_KINDS, index)
    (d0, d1), (w0, w1), (h0, h1), (p0, p1) = DOOR_KINDS[obj]
    depth, width, height, strip = rng.uniform(d0, d1), rng.uniform(w0, w1), rng.uniform(h0, h1), rng.uniform(p0, p1)
    door_height = height - 0.01
    colour = pick(rng, COLOURS)
    side = cycle((1.0, -1.0), index // len(DOOR_KINDS))  # hinge on the body's left (+1, as the microwave) or right
    thickness = rng.uniform(0.014, 0.022)
    geometry = MicrowaveGeometry(
        body_size=(depth, width, height), panel_width=strip, door_thickness=thickness,
        door_mass=rng.uniform(0.4, 1.0) if obj != "safe" else rng.uniform(1.0, 1.5),
        handle_inset=rng.uniform(0.022, 0.035), handle_size=(0.025, 0.016, min(0.12, 0.5 * door_height)),
        hinge_friction=rng.uniform(0.02, 0.10), hinge_damping=rng.uniform(0.12, 0.3),
        shell_rgba=COLOURS[colour], door_rgba=COLOURS[colour], hinge_side=side,
    )
    # the hinge toward the middle of the table, the body beyond it (mirrored for -1)
    hinge_x, hinge_y = rng.uniform(0.50, 0.56), -side * rng.uniform(0.08, 0.22)
    xy = (float(hinge_x + depth / 2 + thickness / 2), float(hinge_y - side * width / 2))
    prompt = pick(rng, DOOR_PROMPTS).format(colour=colour, obj=obj)
    return CloseDoor(f"close_{obj}_{index:02d}", prompt, geometry, nominal_xy=xy,
                     nominal_angle=float(np.radians(rng.uniform(60.0, 88.0))))
