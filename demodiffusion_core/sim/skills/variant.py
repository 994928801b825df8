"""What every skill variant shares: its identity, its colours, and the held-out rule.

A skill variant is an instance of a paper task's class (subclassed here, so the
scene, the success check and the scripted expert are the paper task's machinery)
with its own objects, its own `name` and `prompt` as instance attributes (they
shadow the class attributes of `Task`), and its `skill` (the family's skill group).

The held-out rule (see `demodiffusion_core.sim.skills`) compares each of a variant's
objects with the paper instance's corresponding object through a *signature*: a
tuple of positive sizes (metres) that describe its shape. `log_distance` is the
largest absolute log-ratio over the signature's entries, so 0 is identical and
ln(1.4) means one size differs by a factor of 1.4.
"""
from __future__ import annotations

from typing import ClassVar, Mapping

import numpy as np

from demodiffusion_core.errors import ValidationError

#: Colour names used in prompts, and their RGBA (in [0, 1]).
COLOURS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.80, 0.12, 0.12, 1.0),
    "green": (0.15, 0.62, 0.22, 1.0),
    "blue": (0.15, 0.30, 0.85, 1.0),
    "yellow": (0.92, 0.82, 0.15, 1.0),
    "orange": (0.95, 0.50, 0.10, 1.0),
    "purple": (0.50, 0.20, 0.65, 1.0),
    "white": (0.93, 0.93, 0.93, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "grey": (0.50, 0.50, 0.52, 1.0),
    "brown": (0.45, 0.28, 0.12, 1.0),
    "pink": (0.92, 0.50, 0.65, 1.0),
    "teal": (0.10, 0.55, 0.55, 1.0),
}

#: Directions in the table plane, world frame (the robot base frame: +x away from the
#: robot, +y its left), and how prompts name them.
DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "left": (0.0, 1.0, 0.0),
    "right": (0.0, -1.0, 0.0),
    "forward": (1.0, 0.0, 0.0),
    "back": (-1.0, 0.0, 0.0),
}

#: Outside the neighbourhood of a paper object: some size differs by at least this factor.
MIN_FACTOR = 1.4

Signatures = Mapping[str, tuple[float, ...]]


def log_distance(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Largest |ln(a_i / b_i)| over two equally long tuples of positive sizes."""
    if len(a) != len(b) or not a:
        raise ValidationError(f"signatures: lengths {len(a)} and {len(b)}, expected two equal non-zero lengths")
    x, y = np.asarray(a, float), np.asarray(b, float)
    if np.any(x <= 0) or np.any(y <= 0):
        raise ValidationError(f"signatures: {a} and {b}, expected positive sizes")
    return float(np.max(np.abs(np.log(x / y))))


def outside_paper(variant: Signatures, paper: Signatures, factor: float = MIN_FACTOR) -> bool:
    """Whether every object of `variant` is outside its paper counterpart's
    neighbourhood: some size differs by at least `factor` (see the module docstring)."""
    if set(variant) != set(paper):
        raise ValidationError(f"signatures: objects {sorted(variant)}, expected {sorted(paper)}")
    return all(log_distance(variant[k], paper[k]) >= np.log(factor) for k in paper)


def pick(rng: np.random.Generator, options):
    """One element of a sequence (or key of a dict), drawn uniformly."""
    options = list(options)
    return options[int(rng.integers(len(options)))]


def cycle(options, index: int):
    """Element `index` modulo the length of a sequence (or of a dict's keys): the
    samplers cycle object kinds and directions so that every kind appears."""
    options = list(options)
    return options[index % len(options)]


class SkillVariant:
    """Mixin for a variant of a paper task's class: identity and the held-out check.

    Subclasses list the paper class second (`class CloseLid(SkillVariant, CloseLaptop)`)
    and implement `signatures` for a paper instance and a variant alike.

    Attributes:
        skill: the skill group, e.g. "close_lid".
        name: the variant's name, e.g. "close_chest_03" (instance attribute).
        prompt: its instruction from the skill's templates (instance attribute).
        success_rule: its success check in words (instance attribute).
    """

    skill: ClassVar[str]

    def _set_identity(self, name: str, prompt: str, success_rule: str) -> None:
        self.name = name
        self.prompt = prompt
        self.success_rule = success_rule

    @classmethod
    def signatures(cls, task) -> dict[str, tuple[float, ...]]:
        """The shape signature (positive sizes, metres) of each of `task`'s objects,
        for the paper task and its variants alike."""
        raise NotImplementedError

    @classmethod
    def paper_task(cls):
        """The held-out paper instance this skill's machinery comes from."""
        for base in cls.__mro__[1:]:
            if base is not SkillVariant and "name" in base.__dict__:
                return base()
        raise TypeError(f"{cls.__name__}: no paper task class among its bases")

    def outside_paper(self) -> bool:
        return outside_paper(self.signatures(self), self.signatures(self.paper_task()))

    def describe(self) -> dict:
        return super().describe() | {"skill": self.skill}  # type: ignore[misc]
