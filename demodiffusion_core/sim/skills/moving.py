"""Moving things across the table: dragging containers, wiping, sliding onto a patch.

`DragContainer` reuses the basket task's open box, pinch-the-wall grasp and drag
(`sim.tasks.drag_basket`) with crates, trays, bins and tubs of other sizes, masses
and plate friction, dragged to the robot's left or right or toward it. `WipeWith` reuses the
tissue task's flat pinch-and-stroke (`sim.tasks.wipe_table`) with sponges, cloths,
rags and dusters of other sizes, stroked left, right, forward or back. `SlideOnto`
reuses the iron task's pinch-the-top-handle and slide (`sim.tasks.iron_right`) with
toolboxes, lunchboxes and caddies slid onto a mat, towel or rug lying to the robot's
left or right (a flat patch the object slides over, as the curtain).

Units: metres, kilograms. The object state keeps the paper tasks' layout
(`sim.task.OBJECT_STATE_DIM`): the object's pose, the goal (start + drag or stroke),
articulation 0.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.sim.skills.variant import COLOURS, DIRECTIONS, SkillVariant, cycle, pick
from demodiffusion_core.sim.tasks.drag_basket import BasketGeometry, DragBasket
from demodiffusion_core.sim.tasks.iron_right import IronGeometry, IronRight
from demodiffusion_core.sim.tasks.wipe_table import TissueGeometry, WipeTable

#: Containers: name -> ((length), (width), (height), (mass)) ranges, metres and kg.
CONTAINER_KINDS: dict[str, tuple[tuple[float, float], ...]] = {
    "crate": ((0.26, 0.30), (0.18, 0.22), (0.08, 0.11), (0.35, 0.55)),
    "tray": ((0.24, 0.30), (0.16, 0.20), (0.035, 0.045), (0.2, 0.35)),
    "bin": ((0.12, 0.14), (0.10, 0.12), (0.09, 0.12), (0.15, 0.3)),
    "tub": ((0.14, 0.17), (0.14, 0.17), (0.05, 0.06), (0.15, 0.3)),
}
DRAG_PROMPTS = ("drag the {colour} {obj} {word}", "pull the {obj} {word}", "slide the {colour} {obj} over {word}",
                "move the {obj} {word}")
#: How drag prompts name a direction ("back" is toward the robot).
DRAG_WORDS = {"left": "to the left", "right": "to the right", "back": "toward you"}

#: Wiping tools: name -> ((length), (width), (thickness), (mass)) ranges; the fingers
#: close across the width (the open gripper spans 8 cm).
WIPER_KINDS: dict[str, tuple[tuple[float, float], ...]] = {
    "sponge": ((0.08, 0.11), (0.05, 0.065), (0.02, 0.03), (0.01, 0.03)),
    "cloth": ((0.13, 0.16), (0.05, 0.065), (0.006, 0.01), (0.01, 0.03)),
    "rag": ((0.10, 0.13), (0.035, 0.045), (0.012, 0.018), (0.01, 0.03)),
    "duster": ((0.12, 0.15), (0.04, 0.055), (0.025, 0.035), (0.03, 0.06)),
}
WIPE_PROMPTS = ("wipe the counter with the {colour} {obj}", "wipe {direction} with the {obj}",
                "scrub the desk {direction} with the {obj}", "clean the surface with the {colour} {obj}, moving it {direction}")
#: How wipe prompts name a direction.
WIPE_WORDS = {"left": "to the left", "right": "to the right", "forward": "away from you", "back": "toward you"}


class DragContainer(SkillVariant, DragBasket):
    """Drag an open container (crate, tray, bin, tub) to the robot's left or right, or toward it."""

    skill = "drag"

    def __init__(self, name: str, prompt: str, geometry: BasketGeometry, *, nominal_xy: tuple[float, float],
                 direction: tuple[float, float, float], drag_distance: float) -> None:
        self._set_identity(name, prompt, f"at the end the container rests upright on the table and its centre has "
                           f"moved at least {0.6 * drag_distance * 100:.0f} cm along the asked direction")
        self.geometry = geometry
        self.nominal_xy = nominal_xy
        self.drag_direction = direction
        self.drag_distance = drag_distance
        self.success_distance = 0.6 * drag_distance

    @classmethod
    def signatures(cls, task: DragBasket) -> dict[str, tuple[float, ...]]:
        g = task.geometry
        return {"container": (g.length, g.width, g.height)}


def sample_drag(rng: np.random.Generator, index: int) -> DragContainer:
    obj = cycle(CONTAINER_KINDS, index)
    (l0, l1), (w0, w1), (h0, h1), (m0, m1) = CONTAINER_KINDS[obj]
    height = rng.uniform(h0, h1)
    plate = 0.008
    colour = pick(rng, COLOURS)
    geometry = BasketGeometry(
        length=rng.uniform(l0, l1), width=rng.uniform(w0, w1), height=height, wall=rng.uniform(0.006, 0.01),
        plate=plate, mass=rng.uniform(m0, m1), plate_friction=(rng.uniform(0.35, 0.6), 0.005, 0.0001),
        grip_depth=min(0.019, 0.5 * (height - plate) + 0.004), rgba=COLOURS[colour],
    )
    direction = cycle(DRAG_WORDS, index)
    vec = DIRECTIONS[direction]
    start = np.array([0.51, 0.0]) - np.asarray(vec[:2]) * rng.uniform(0.04, 0.10) + rng.uniform(-0.04, 0.04, 2)
    xy = (float(start[0]), float(start[1]))
    prompt = pick(rng, DRAG_PROMPTS).format(colour=colour, obj=obj, word=DRAG_WORDS[direction])
    return DragContainer(f"drag_{obj}_{index:02d}", prompt, geometry, nominal_xy=xy, direction=vec,
                         drag_distance=float(rng.uniform(0.15, 0.21)))


class WipeWith(SkillVariant, WipeTable):
    """Pinch a wiping tool (sponge, cloth, rag, duster) and stroke it across the table."""

    skill = "wipe"

    def __init__(self, name: str, prompt: str, geometry: TissueGeometry, *, nominal_xy: tuple[float, float],
                 stroke: tuple[float, float, float]) -> None:
        length = float(np.linalg.norm(stroke))
        self._set_identity(name, prompt, f"at the end the tool lies flat on the table and its centre has moved at "
                           f"least {0.6 * length * 100:.0f} cm across it")
        self.geometry = geometry
        self.nominal_xy = nominal_xy
        self.stroke = stroke
        self.success_distance = 0.6 * length

    @classmethod
    def signatures(cls, task: WipeTable) -> dict[str, tuple[float, ...]]:
        return {"wiper": tuple(task.geometry.size)}


def sample_wipe(rng: np.random.Generator, index: int) -> WipeWith:
    obj = cycle(WIPER_KINDS, index)
    (l0, l1), (w0, w1), (t0, t1), (m0, m1) = WIPER_KINDS[obj]
    colour = pick(rng, COLOURS)
    geometry = TissueGeometry(size=(rng.uniform(l0, l1), rng.uniform(w0, w1), rng.uniform(t0, t1)),
                              mass=rng.uniform(m0, m1), rgba=COLOURS[colour])
    direction = cycle(DIRECTIONS, index + index // len(WIPER_KINDS))
    vec = np.asarray(DIRECTIONS[direction])
    length = rng.uniform(0.15, 0.20)
    start = np.array([0.50, 0.0]) - vec[:2] * rng.uniform(0.05, 0.09) + rng.uniform(-0.03, 0.03, 2)
    prompt = pick(rng, WIPE_PROMPTS).format(colour=colour, obj=obj, direction=WIPE_WORDS[direction])
    return WipeWith(f"wipe_{obj}_{index:02d}", prompt, geometry, nominal_xy=(float(start[0]), float(start[1])),
                    stroke=tuple(float(v) for v in length * vec))


#: Objects with a handle on top: name -> ((length), (width), (height), (mass)) ranges
#: of the body, metres and kg (the handle is sized from the body).
HANDLED_KINDS: dict[str, tuple[tuple[float, float], ...]] = {
    "toolbox": ((0.23, 0.27), (0.10, 0.13), (0.07, 0.09), (0.5, 0.8)),
    "lunchbox": ((0.16, 0.20), (0.12, 0.14), (0.06, 0.08), (0.3, 0.5)),
    "caddy": ((0.20, 0.24), (0.14, 0.17), (0.04, 0.06), (0.3, 0.5)),
}
#: Flat patches: name -> ((size x), (size y)) ranges, metres.
PATCH_KINDS: dict[str, tuple[tuple[float, float], ...]] = {
    "mat": ((0.18, 0.21), (0.12, 0.14)),
    "towel": ((0.32, 0.38), (0.12, 0.14)),
    "rug": ((0.40, 0.44), (0.28, 0.30)),
}
SLIDE_PROMPTS = ("slide the {colour} {obj} onto the {target}", "move the {obj} onto the {target_colour} {target}",
                 "slide the {obj} over to the {target} on the {side}", "put the {obj} on the {target} by sliding it")


class SlideOnto(SkillVariant, IronRight):
    """Pinch an object's top handle and slide it onto a flat patch beside it."""

    skill = "slide"

    def __init__(self, name: str, prompt: str, geometry: IronGeometry, *, patch_size: tuple[float, float],
                 patch_rgba: tuple[float, float, float, float], nominal_object: tuple[float, float],
                 nominal_patch: tuple[float, float]) -> None:
        self._set_identity(name, prompt, "at the end the object stands upright on the table and its footprint "
                           "overlaps the patch")
        self.geometry = geometry
        self.curtain_size = patch_size
        self.curtain_rgba = patch_rgba
        self.nominal_iron_xy = nominal_object
        self.nominal_curtain_xy = nominal_patch

    @classmethod
    def signatures(cls, task: IronRight) -> dict[str, tuple[float, ...]]:
        g = task.geometry
        return {"object": (g.base[0], g.base[1], g.base[2] + g.handle[2]), "patch": tuple(task.curtain_size)}


def sample_slide(rng: np.random.Generator, index: int) -> SlideOnto:
    obj, target = cycle(HANDLED_KINDS, index), cycle(PATCH_KINDS, index + index // len(HANDLED_KINDS))
    (l0, l1), (w0, w1), (h0, h1), (m0, m1) = HANDLED_KINDS[obj]
    length, width, height, mass = (float(rng.uniform(*r)) for r in ((l0, l1), (w0, w1), (h0, h1), (m0, m1)))
    colour, target_colour = pick(rng, COLOURS), pick(rng, COLOURS)
    handle = (float(length * rng.uniform(0.4, 0.6)), float(rng.uniform(0.02, 0.028)), float(rng.uniform(0.032, 0.045)))
    geometry = IronGeometry(base=(length, width, height), handle=handle, base_mass=0.9 * mass, handle_mass=0.1 * mass,
                            soleplate_friction=(float(rng.uniform(0.25, 0.4)), 0.005, 0.0001),
                            rgba=COLOURS[colour], handle_rgba=COLOURS[pick(rng, COLOURS)])
    patch = tuple(float(rng.uniform(*r)) for r in PATCH_KINDS[target])
    side = cycle(("right", "left"), index)
    sign = DIRECTIONS[side][1]
    start = (float(rng.uniform(0.47, 0.53)), float(-sign * rng.uniform(0.04, 0.08)))
    reach = float(np.hypot(length, width) / 2)  # the object's footprint at any yaw stays within this of its centre
    patch_xy = (float(rng.uniform(0.47, 0.53)), start[1] + sign * (reach + 0.04 + patch[1] / 2))
    prompt = pick(rng, SLIDE_PROMPTS).format(colour=colour, obj=obj, target=target, target_colour=target_colour,
                                             side=side)
    return SlideOnto(f"slide_{obj}_onto_{target}_{index:02d}", prompt, geometry, patch_size=patch,
                     patch_rgba=COLOURS[target_colour], nominal_object=start, nominal_patch=patch_xy)
