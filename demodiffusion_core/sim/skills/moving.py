"""Moving things across the table: dragging containers, wiping with a cloth or sponge.

`DragContainer` reuses the basket task's open box, pinch-the-wall grasp and drag
(`sim.tasks.drag_basket`) with crates, trays, bins and tubs of other sizes, masses
and plate friction, dragged to the robot's left or right or toward it. `WipeWith` reuses the
tissue task's flat pinch-and-stroke (`sim.tasks.wipe_table`) with sponges, cloths,
rags and dusters of other sizes, stroked left, right, forward or back.

Units: metres, kilograms. The object state keeps the paper tasks' layout
(`sim.task.OBJECT_STATE_DIM`): the object's pose, the goal (start + drag or stroke),
articulation 0.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.sim.skills.variant import COLOURS, DIRECTIONS, SkillVariant, cycle, pick
from demodiffusion_core.sim.tasks.drag_basket import BasketGeometry, DragBasket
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
