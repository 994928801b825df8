"""`training_family`: the skill variants the generalist prior trains on (see the package docstring)."""
from __future__ import annotations

from typing import Callable

import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.skills.blocks import sample_pick, sample_push
from demodiffusion_core.sim.skills.hinged import sample_close_door, sample_close_lid
from demodiffusion_core.sim.skills.moving import sample_drag, sample_slide, sample_wipe
from demodiffusion_core.sim.skills.placing import sample_place
from demodiffusion_core.sim.skills.variant import SkillVariant
from demodiffusion_core.sim.task import Task

#: Skill name -> sampler (rng, index) -> variant, in a fixed order (the order seeds depend on).
SKILL_SAMPLERS: dict[str, Callable[[np.random.Generator, int], SkillVariant]] = {
    "close_lid": sample_close_lid,
    "close_door": sample_close_door,
    "drag": sample_drag,
    "wipe": sample_wipe,
    "place": sample_place,
    "pick": sample_pick,
    "push": sample_push,
    "slide": sample_slide,
}

#: The skills `training_family` draws by default: those of the bundled prior's dataset.
#: "slide" was added after that prior was trained; it is opt-in (`skills=`), so that
#: `make policy` still rebuilds the bundled prior's data (each skill draws from its own
#: stream, keyed by its index above, so leaving one out changes no other variant).
DEFAULT_SKILLS: tuple[str, ...] = ("close_lid", "close_door", "drag", "wipe", "place", "pick", "push")

#: Words naming the paper tasks' objects: no family prompt contains one.
PAPER_OBJECT_WORDS = ("laptop", "microwave", "basket", "tissue", "iron", "curtain", "bear", "doll", "bowl", "stove",
                      "banana", "plate")

#: Redraws allowed per variant before giving up on the held-out rule.
MAX_DRAWS = 100


def skill_of(task: Task) -> str:
    """The skill group of a task: a variant's `skill`, a paper task's own name."""
    return getattr(task, "skill", task.name)


def _draw(skill: str, rng: np.random.Generator, index: int) -> SkillVariant:
    for _ in range(MAX_DRAWS):
        variant = SKILL_SAMPLERS[skill](rng, index)
        words = variant.prompt.split()
        if variant.outside_paper() and not any(w in words for w in PAPER_OBJECT_WORDS):
            return variant
    raise RuntimeError(f"{skill}: no variant outside the paper instance's neighbourhood in {MAX_DRAWS} draws")


def training_family(variants_per_skill: int = 8, seed: int = 0, skills: tuple[str, ...] | None = None) -> list[Task]:
    """The family's tasks: `variants_per_skill` variants of each skill, interleaved
    (variant 0 of every skill, then variant 1, ...), deterministic from `seed`.

    Args:
        variants_per_skill: variants per skill (>= 1).
        seed: the family's seed (>= 0); each skill draws from SeedSequence(seed, spawn_key=(skill index,)).
        skills: a subset of `SKILL_SAMPLERS` (default: `DEFAULT_SKILLS`).
    """
    if isinstance(variants_per_skill, bool) or not isinstance(variants_per_skill, (int, np.integer)) or variants_per_skill < 1:
        raise ValidationError(f"variants_per_skill: {variants_per_skill!r}, expected a positive integer")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValidationError(f"seed: {seed!r}, expected a non-negative integer")
    chosen = DEFAULT_SKILLS if skills is None else tuple(skills)
    unknown = [s for s in chosen if s not in SKILL_SAMPLERS]
    if unknown or not chosen:
        raise ValidationError(f"skills: {list(chosen)}, expected a non-empty subset of {list(SKILL_SAMPLERS)}")
    per_skill = []
    for skill in chosen:
        key = list(SKILL_SAMPLERS).index(skill)
        rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(key,)))
        per_skill.append([_draw(skill, rng, i) for i in range(int(variants_per_skill))])
    return [variants[i] for i in range(int(variants_per_skill)) for variants in per_skill]
