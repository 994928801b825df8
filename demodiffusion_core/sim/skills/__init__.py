"""The generalist pre-training family: procedural tabletop skills without the paper's tasks.

The prior that DemoDiffusion refines with must meet the paper's eight tasks
(`sim.tasks`) as unseen tasks, the way Pi-0 met them. This package makes the tasks it
trains on instead: variants of eight skills a DROID-like prior knows,

- close_lid: chests, boxes, cases, trunks (a lid on a horizontal hinge);
- close_door: cabinets, cupboards, safes, lockers (a door on a vertical hinge, on
  the left or the right edge);
- drag: crates, trays, bins, tubs dragged to the left, the right or toward the robot;
- wipe: sponges, cloths, rags, dusters stroked left, right, forward or back;
- place: mugs, cups, pots, jars put on trays, mats, boards, coasters;
- pick: blocks, cubes, cans, bricks pinched from above and lifted;
- push: blocks, cubes, pucks, boxes pushed left, right or forward with closed fingers;
- slide (opt-in, not in `DEFAULT_SKILLS`: added after the bundled prior was trained):
  toolboxes, lunchboxes, caddies slid by their top handle onto a mat, towel or rug on
  the left or right;

with sizes, proportions, masses, hinge friction, colours, positions and directions
drawn per variant, and prompts from templates ("close the red chest", "shut the
cupboard door", "drag the green crate to the left", "put the mug on the tray").
Each variant of close_lid, close_door, drag, wipe, place and slide is an instance of a paper task's class
(`skills.variant.SkillVariant`), so its scene, success check and scripted expert are
that task's machinery; pick and push have their own small task classes over one
loose block (`skills.blocks`), as no paper task grasps or pushes a plain block. Every
variant's object state has the paper tasks' layout (`sim.task.OBJECT_STATE_DIM`).

Held out (the exclusion rule; `tests/sim/test_skills.py` checks it)
-------------------------------------------------------------------
1. No variant's prompt equals or contains a paper task's prompt, and no prompt names
   a paper object: laptop, microwave, basket, tissue, iron, curtain, bear, doll,
   bowl, stove, banana, plate.
2. No variant's name is a paper task's name.
3. Geometry: every object of a variant differs from the corresponding object of the
   paper instance whose machinery it reuses by a factor of at least
   `variant.MIN_FACTOR` (1.4) in at least one size of its signature
   (`SkillVariant.signatures`: container depth, width, height and lid length against
   the laptop; body depth, width, height and door width against the microwave;
   length, width, height against the basket; the three sizes against the tissue;
   body length, width and height with the handle against the iron, and the patch's
   size against the curtain's;
   vessel radius and height against the bowl and target sizes against the stove;
   for pick and push, the block's bounding box against the nearest paper object's,
   the bear's and the iron's).
   The sampler redraws a variant until it satisfies the rule.

Determinism: `training_family(n, seed)` is a pure function of its arguments; each
skill draws from its own generator (seed, skill index), so adding variants to one
skill does not change the others'.
"""
from __future__ import annotations

from demodiffusion_core.sim.skills.family import (
    PAPER_OBJECT_WORDS,
    DEFAULT_SKILLS,
    SKILL_SAMPLERS,
    skill_of,
    training_family,
)

__all__ = ["DEFAULT_SKILLS", "PAPER_OBJECT_WORDS", "SKILL_SAMPLERS", "skill_of", "training_family"]
