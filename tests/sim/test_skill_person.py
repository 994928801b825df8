"""The person-like human on the generalist skill family (`sim/skills/person.py`): every
skill has a person's strategy, its first contact touches the object MuJoCo compiled for
the variant, it follows the variant's own direction and distance, and a person episode
of a family variant is recorded like a paper task's.

Independent references: the compiled MuJoCo geoms (signed distances as in
test_human_strategies), the variants' own task parameters, the task's success check."""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.sim.hand_model import HandShape
from demodiffusion_core.sim.human import HumanDemoParams, synthesize_demo
from demodiffusion_core.sim.human_strategies import CloseLaptopHuman, palm_rotation_of, strategy_for
from demodiffusion_core.sim.person_episodes import run_person_episode
from demodiffusion_core.sim.skills import SKILL_SAMPLERS, training_family
from demodiffusion_core.sim.skills.person import SKILL_STRATEGIES, PushBlockHuman
from demodiffusion_core.sim.task import TaskEnv
from demodiffusion_core.sim.tasks import make_task
from tests.sim.test_human_strategies import assert_first_contact

CLEAN = HumanDemoParams(shape=HandShape()).clean()
#: One variant per skill (variant 1: the second of each; doors hinge on both sides over the family).
VARIANTS = {t.skill: t for t in training_family(2, 0, skills=tuple(SKILL_SAMPLERS))[len(SKILL_SAMPLERS):]}

#: Skill -> (geom names the first contact is on or in, "surface" or "inside").
FIRST_CONTACT = {
    "close_lid": (("laptop_lid_geom",), "surface"),
    "close_door": (("microwave_door_geom",), "surface"),
    "drag": (tuple(f"basket_wall_{w}" for w in ("left", "right", "front", "back")), "surface"),
    "wipe": (("tissue_geom",), "surface"),
    "place": (tuple(f"bowl_wall_{i}" for i in range(12)), "inside"),
    "pick": (("block_geom",), "inside"),
    "push": (("block_geom",), "surface"),
    "slide": (("iron_handle",), "inside"),
}


def test_every_skill_has_a_person_strategy():
    assert set(SKILL_STRATEGIES) == set(SKILL_SAMPLERS) == set(VARIANTS)
    for skill, task in VARIANTS.items():
        assert type(strategy_for(task)) is SKILL_STRATEGIES[skill]
    # Paper tasks keep their own, by task or by name.
    assert type(strategy_for(make_task("close_laptop"))) is type(strategy_for("close_laptop")) is CloseLaptopHuman


@pytest.fixture(scope="module")
def demos():
    return {skill: synthesize_demo(task, CLEAN, np.random.default_rng(0)) for skill, task in VARIANTS.items()}


@pytest.mark.parametrize("skill", sorted(FIRST_CONTACT))
def test_first_contact_touches_the_variants_object(demos, skill):
    demo, task = demos[skill], VARIANTS[skill]
    assert demo.strategy == task.name and len(demo.contact_frames) >= 2
    assert_first_contact(task, demo, *FIRST_CONTACT[skill])


@pytest.mark.parametrize("skill, along", [("push", "distance"), ("drag", "drag_distance"), ("wipe", "stroke")])
def test_the_hand_moves_the_variants_own_way(demos, skill, along):
    """The contact moves by the variant's own vector (direction x distance), not the paper task's."""
    demo, task = demos[skill], VARIANTS[skill]
    if along == "stroke":
        expected = np.asarray(task.stroke)
    elif along == "distance":
        expected = task.distance * np.asarray(task.direction)
    else:
        expected = task.drag_distance * np.asarray(task.drag_direction)
    moved = demo.contact_points[-1] - demo.contact_points[0]
    np.testing.assert_allclose(moved[:2], expected[:2], atol=2e-3)


def test_push_pads_face_the_push(demos):
    """While pushing, the palm faces the push direction (its palmar axis within 50 deg
    of it) and the fingers point down: the pads, not the back of the hand, push."""
    demo, task = demos["push"], VARIANTS["push"]
    assert demo.hand_point == PushBlockHuman.hand_point
    d = np.asarray(task.direction)
    for frame in demo.contact_frames:
        R = palm_rotation_of(demo.clean_keypoints[frame])
        assert R[:, 2] @ d > np.cos(np.radians(50.0)) and R[2, 0] < -0.5


def test_doors_hinged_on_either_side_are_pushed_on_their_face():
    doors = [t for t in training_family(8, 0, skills=("close_door",))]
    sides = {t.geometry.hinge_side for t in doors}
    assert sides == {1.0, -1.0}
    right_hinged = next(t for t in doors if t.geometry.hinge_side < 0)
    demo = synthesize_demo(right_hinged, CLEAN, np.random.default_rng(0))
    assert_first_contact(right_hinged, demo, ("microwave_door_geom",), "surface")


def test_a_person_episode_of_a_family_variant_is_recorded_and_checked():
    task = VARIANTS["close_door"]
    ep = run_person_episode(task, 0, spread=2.0, distractors=1, stream="train")
    assert ep.task_name == task.name and ep.prompt == task.prompt
    assert ep.actions.shape == (len(ep.q), 8)
    env = TaskEnv(task, ep.layout)  # the recorded actions, replayed open loop, give the recorded success
    env.reset(ep.q[0])
    for action in ep.actions:
        env.step(action)
    assert env.success() == ep.success
    env.close()
