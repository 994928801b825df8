"""The registry of simulated tasks: name -> Task class.

Each task lives in its own module here and is listed in `TASK_CLASSES`.
"""
from __future__ import annotations

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.task import Task

TASK_CLASSES: dict[str, type[Task]] = {}


def task_names() -> list[str]:
    return list(TASK_CLASSES)


def make_task(name: str) -> Task:
    """A task by name; unknown names raise with the list of known ones."""
    try:
        return TASK_CLASSES[name]()
    except KeyError:
        raise ValidationError(f"task: unknown {name!r}, expected one of {', '.join(TASK_CLASSES) or '(none yet)'}") from None
