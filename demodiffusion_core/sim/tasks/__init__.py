"""The registry of simulated tasks: name -> Task class, in the paper's table order.

Each task lives in its own module here.
"""
from __future__ import annotations

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.task import Task
from demodiffusion_core.sim.tasks.banana_on_plate import BananaOnPlate
from demodiffusion_core.sim.tasks.bowl_on_stove import BowlOnStove
from demodiffusion_core.sim.tasks.close_laptop import CloseLaptop
from demodiffusion_core.sim.tasks.close_microwave import CloseMicrowave
from demodiffusion_core.sim.tasks.drag_basket import DragBasket
from demodiffusion_core.sim.tasks.iron_right import IronRight
from demodiffusion_core.sim.tasks.pick_bear import PickBear
from demodiffusion_core.sim.tasks.wipe_table import WipeTable

TASK_CLASSES: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (CloseLaptop, CloseMicrowave, DragBasket, WipeTable, IronRight, PickBear, BowlOnStove, BananaOnPlate)
}


def task_names() -> list[str]:
    return list(TASK_CLASSES)


def make_task(name: str) -> Task:
    """A task by name; unknown names raise with the list of known ones."""
    try:
        return TASK_CLASSES[name]()
    except KeyError:
        raise ValidationError(f"task: unknown {name!r}, expected one of {', '.join(TASK_CLASSES)}") from None
