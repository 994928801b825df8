"""The generalist skill family (`demodiffusion_core.sim.skills`): held out, deterministic, solvable.

References: the paper tasks' own prompts, names and default geometry (read from their
classes, not from the family's signature code), and the simulator state itself.
"""
from __future__ import annotations

import dataclasses
import json
import pickle

import numpy as np
import pytest

from app.cli import main  # first: it selects headless EGL before mujoco is imported
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.dataset import DatasetConfig, generate_dataset, load_episode, load_manifest
from demodiffusion_core.sim.episodes import EpisodeJob, episode_layout, run_job
from demodiffusion_core.sim.skills import DEFAULT_SKILLS, PAPER_OBJECT_WORDS, SKILL_SAMPLERS, skill_of, training_family

#: Every skill, the opt-in ones included.
ALL_SKILLS = tuple(SKILL_SAMPLERS)
from demodiffusion_core.sim.skills.blocks import BlockTask, PickBlock
from demodiffusion_core.sim.skills.hinged import CloseDoor, CloseLid
from demodiffusion_core.sim.skills.moving import DragContainer, SlideOnto, WipeWith
from demodiffusion_core.sim.skills.placing import PlaceVessel
from demodiffusion_core.sim.skills.variant import MIN_FACTOR, log_distance, outside_paper
from demodiffusion_core.sim.task import OBJECT_STATE_DIM, TaskEnv
from demodiffusion_core.sim.tasks import TASK_CLASSES
from demodiffusion_core.sim.tasks.bowl_on_stove import BowlOnStove
from demodiffusion_core.sim.tasks.close_laptop import HINGE as LID_HINGE
from demodiffusion_core.sim.tasks.close_laptop import CloseLaptop, LaptopGeometry
from demodiffusion_core.sim.tasks.close_microwave import HINGE as DOOR_HINGE
from demodiffusion_core.sim.tasks.close_microwave import CloseMicrowave
from demodiffusion_core.sim.tasks.drag_basket import DragBasket
from demodiffusion_core.sim.tasks.iron_right import IronRight
from demodiffusion_core.sim.tasks.pick_bear import PickBear
from demodiffusion_core.sim.tasks.wipe_table import WipeTable

PAPER_PROMPTS = [cls.prompt for cls in TASK_CLASSES.values()]


@pytest.fixture(scope="module")
def family():
    return training_family(8, 0, skills=ALL_SKILLS)


def one_per_skill(family):
    seen = {}
    for task in family:
        seen.setdefault(skill_of(task), task)
    return list(seen.values())


def compiled_extent(task, body: str) -> np.ndarray:
    """(3,) world-axis extent, metres, of a body's colliding geoms in the task's
    nominal scene, from the compiled MuJoCo model's geom bounding boxes."""
    env = TaskEnv(task, task.nominal_layout())
    try:
        env.reset()
        model, data = env.model, env.data
        corners = []
        for geom in range(model.ngeom):
            if model.geom_bodyid[geom] != model.body(body).id or model.geom_contype[geom] == 0:
                continue
            centre, half = model.geom_aabb[geom, :3], model.geom_aabb[geom, 3:]
            rot = data.geom_xmat[geom].reshape(3, 3)
            for signs in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).T.reshape(-1, 3):
                corners.append(data.geom_xpos[geom] + rot @ (centre + signs * half))
        corners = np.array(corners)
        return corners.max(axis=0) - corners.min(axis=0)
    finally:
        env.close()


def paper_sizes(task) -> dict[str, np.ndarray]:
    """Each object's sizes in the signature order, read from the paper class's own
    defaults (an independent reading of what `signatures` compares against)."""
    if isinstance(task, CloseLid):
        g = CloseLaptop().geometry
        return {"container": np.array([*g.base_size, g.lid_length])}
    if isinstance(task, CloseDoor):
        g = CloseMicrowave().geometry
        return {"furniture": np.array([*g.body_size, g.body_size[1] - g.panel_width])}
    if isinstance(task, DragContainer):
        g = DragBasket.geometry
        return {"container": np.array([g.length, g.width, g.height])}
    if isinstance(task, WipeWith):
        return {"wiper": np.array(WipeTable.geometry.size)}
    if isinstance(task, PlaceVessel):
        return {"vessel": np.array([BowlOnStove.bowl.radius, BowlOnStove.bowl.height]),
                "target": np.array(BowlOnStove.stove.size)}
    if isinstance(task, SlideOnto):
        return {"object": compiled_extent(IronRight(), "iron"), "patch": np.array(IronRight.curtain_size)}
    if isinstance(task, PickBlock):
        return {"object": compiled_extent(PickBear(), "bear")}
    if isinstance(task, BlockTask):
        return {"object": compiled_extent(IronRight(), "iron")}
    raise AssertionError(f"unknown variant {task!r}")


def variant_sizes(task) -> dict[str, np.ndarray]:
    if isinstance(task, CloseLid):
        return {"container": np.array([*task.geometry.base_size, task.geometry.lid_length])}
    if isinstance(task, CloseDoor):
        return {"furniture": np.array([*task.geometry.body_size, task.geometry.door_width])}
    if isinstance(task, DragContainer):
        g = task.geometry
        return {"container": np.array([g.length, g.width, g.height])}
    if isinstance(task, SlideOnto):
        return {"object": compiled_extent(task, "iron"), "patch": np.array(task.curtain_size)}
    if isinstance(task, (WipeWith, BlockTask)):
        return {"wiper" if isinstance(task, WipeWith) else "object": np.array(task.geometry.size)}
    return {"vessel": np.array([task.bowl.radius, task.bowl.height]), "target": np.array(task.stove.size)}


# ---------------------------------------------------------------------- held out


@pytest.mark.parametrize("seed", [0, 1])
def test_no_paper_prompt_name_or_object_word(seed):
    family = training_family(8, seed, skills=ALL_SKILLS)
    assert len(family) == 8 * len(SKILL_SAMPLERS)
    assert [t.skill for t in training_family(1, seed)] == list(DEFAULT_SKILLS)
    assert len({t.name for t in family}) == len(family), "variant names are unique"
    for task in family:
        assert task.name not in TASK_CLASSES
        assert not any(p in task.prompt for p in PAPER_PROMPTS), task.prompt
        assert not set(task.prompt.split()) & set(PAPER_OBJECT_WORDS), task.prompt


@pytest.mark.parametrize("seed", [0, 1])
def test_every_object_outside_the_paper_geometry_neighbourhood(seed):
    for task in training_family(8, seed, skills=ALL_SKILLS):
        assert task.outside_paper()
        paper, mine = paper_sizes(task), variant_sizes(task)
        for key, sizes in paper.items():
            ratio = np.abs(np.log(mine[key] / sizes))
            assert ratio.max() >= np.log(MIN_FACTOR) - 1e-12, (task.name, key, mine[key], sizes)


def test_the_rule_rejects_the_paper_instance_and_its_near_copies():
    laptop = CloseLaptop()
    assert log_distance((0.2, 0.3), (0.2, 0.3)) == 0.0
    assert log_distance((0.2, 0.3), (0.28, 0.3)) == pytest.approx(np.log(1.4))
    paper = CloseLid.signatures(laptop)
    assert not outside_paper(paper, paper)
    g = laptop.geometry
    near = CloseLid("close_case_99", "close the case", LaptopGeometry(base_size=tuple(1.3 * s for s in g.base_size),
                                                                  lid_length=1.3 * g.lid_length),
                    nominal_xy=(0.5, 0.0), nominal_angle=1.6)
    assert not near.outside_paper()
    far = CloseLid("close_chest_99", "close the chest", LaptopGeometry(base_size=(0.2, 0.3, 0.1)),
                   nominal_xy=(0.5, 0.0), nominal_angle=1.6)
    assert far.outside_paper()
    with pytest.raises(ValidationError, match="objects"):
        outside_paper({"a": (1.0,)}, {"b": (1.0,)})


# ---------------------------------------------------------------------- determinism


def test_family_is_deterministic_from_its_seed():
    def fingerprint(tasks):
        return [(t.name, t.prompt, repr(variant_sizes(t)), t.nominal_layout()) for t in tasks]

    assert fingerprint(training_family(3, 5)) == fingerprint(training_family(3, 5))
    assert fingerprint(training_family(3, 5)) != fingerprint(training_family(3, 6))
    # each skill draws from its own stream: more variants extend, never change, the first ones
    assert fingerprint(training_family(2, 5)) == fingerprint(training_family(3, 5))[: 2 * len(DEFAULT_SKILLS)]
    # an opt-in skill changes no default variant
    everything = fingerprint(training_family(2, 5, skills=ALL_SKILLS))
    assert [f for f in everything if not f[0].startswith("slide_")] == fingerprint(training_family(2, 5))
    only = training_family(2, 5, skills=("wipe",))
    assert fingerprint(only) == [f for f in fingerprint(training_family(2, 5)) if f[0].startswith("wipe_")]


def test_every_object_kind_appears():
    from demodiffusion_core.sim.skills import blocks, hinged, moving, placing

    kinds = {"close_lid": hinged.LID_KINDS, "close_door": hinged.DOOR_KINDS, "drag": moving.CONTAINER_KINDS,
             "wipe": moving.WIPER_KINDS, "place": placing.VESSEL_KINDS, "pick": blocks.PICK_KINDS,
             "push": blocks.PUSH_KINDS, "slide": moving.HANDLED_KINDS}
    assert set(kinds) == set(SKILL_SAMPLERS)
    family = training_family(4, 9, skills=ALL_SKILLS)
    for skill, names in kinds.items():
        seen = {t.name.split("_")[1] for t in family if t.skill == skill}
        assert seen == set(names), skill
    targets = {t.name.split("_on_")[1].rsplit("_", 1)[0] for t in family if t.skill == "place"}
    assert targets == set(placing.TARGET_KINDS)
    patches = {t.name.split("_onto_")[1].rsplit("_", 1)[0] for t in family if t.skill == "slide"}
    assert patches == set(moving.PATCH_KINDS)


@pytest.mark.parametrize("bad", [0, -1, True, 1.5])
def test_bad_arguments_are_refused(bad):
    with pytest.raises(ValidationError, match="variants_per_skill"):
        training_family(bad, 0)
    with pytest.raises(ValidationError, match="skills"):
        training_family(1, 0, skills=("juggle",))


def test_variants_pickle_by_module_path(family):
    for task in one_per_skill(family):
        copy = pickle.loads(pickle.dumps(task))
        assert type(copy) is type(task)
        assert (copy.name, copy.prompt, copy.describe()) == (task.name, task.prompt, task.describe())
        assert copy.nominal_layout() == task.nominal_layout()


# ---------------------------------------------------------------------- scenes, state, experts


def test_object_state_has_the_shared_layout(family):
    for task in one_per_skill(family):
        env = TaskEnv(task, episode_layout(task, 0, stream="train", spread=2.0, distractors=1))
        try:
            state = env.reset().object_state
            assert state.shape == (OBJECT_STATE_DIM,)
            assert np.linalg.norm(state[3:7]) == pytest.approx(1.0, abs=1e-9)
            if isinstance(task, CloseLid):
                assert state[10] == pytest.approx(env.joint_position(LID_HINGE))
                assert state[10] == pytest.approx(env.layout.param("lid_angle"), abs=1e-6)
            elif isinstance(task, CloseDoor):
                assert state[10] == pytest.approx(env.joint_position(DOOR_HINGE))
            else:
                assert state[10] == 0.0
            if isinstance(task, DragContainer):
                start = np.array(env.layout.objects[0].pos)
                expected = start + task.drag_distance * np.asarray(task.drag_direction)
                np.testing.assert_allclose(state[7:10], expected, atol=1e-9)
                np.testing.assert_allclose(state[:3], start, atol=2e-3)  # resting where placed
        finally:
            env.close()


def test_each_skills_expert_succeeds_and_a_still_robot_does_not(family):
    for task in one_per_skill(family):
        results = []
        for seed in (0, 1, 2):  # the first layout that the expert solves will do
            results.append(run_job(EpisodeJob(task=task, seed=seed, spread=2.0, distractors=1, stream="train")))
            if results[-1].success:
                break
        assert results[-1].success, (task.name, [ep.error for ep in results])
        ep = results[-1]
        assert ep.task_name == task.name and ep.prompt == task.prompt
        assert ep.object_state.shape[1] == OBJECT_STATE_DIM
        env = TaskEnv(task, episode_layout(task, 0, stream="train", spread=2.0, distractors=1))
        try:
            env.reset()
            for _ in range(30):
                env.step(np.zeros(8))
            assert not env.success(), f"{task.name}: succeeded without the robot doing anything"
        finally:
            env.close()


@pytest.mark.slow
def test_every_variant_of_the_default_family_is_solvable():
    for task in training_family(8, 0, skills=ALL_SKILLS):
        results = []
        for seed in (0, 1, 2):
            results.append(run_job(EpisodeJob(task=task, seed=seed, spread=2.0, distractors=seed, stream="train")))
            if results[-1].success:
                break
        assert results[-1].success, (task.name, task.prompt, [ep.error for ep in results])


# ---------------------------------------------------------------------- dataset


def test_dataset_draws_the_family_and_records_it(tmp_path):
    config = DatasetConfig(episodes=len(DEFAULT_SKILLS), workers=1, variants_per_skill=1, family_seed=2,
                           max_distractors=0, noise_fraction=0.0)
    summary = generate_dataset(tmp_path, config, progress=False)
    manifest = load_manifest(tmp_path)
    family = training_family(1, 2)
    assert manifest["family"] == "generalist"
    assert manifest["training_tasks"] == [{"name": t.name, "prompt": t.prompt, "skill": t.skill} for t in family]
    assert set(summary.per_skill) == set(DEFAULT_SKILLS)
    assert manifest["counts"]["per_skill"] == summary.per_skill
    assert sum(c["attempted"] for c in summary.per_skill.values()) == len(DEFAULT_SKILLS)
    for entry in manifest["episodes"]:
        arrays = load_episode(tmp_path / entry["file"])
        task = next(t for t in family if t.name == entry["task"])
        assert str(arrays["prompt"]) == task.prompt
        assert arrays["object_state"].shape[1] == OBJECT_STATE_DIM


def test_paper_tasks_need_the_paper_family():
    with pytest.raises(ValidationError, match="family"):
        DatasetConfig(episodes=1, tasks=("close_laptop",))
    with pytest.raises(ValidationError, match="family"):
        DatasetConfig(episodes=1, family="everything")
    assert DatasetConfig(episodes=1, tasks=("close_laptop",), family="paper").tasks == ("close_laptop",)


def test_cli_writes_paper_tasks_when_asked(tmp_path, capsys):
    assert main(["sim", "dataset", "--tasks", "close_laptop", "--episodes", "1", "--max-distractors", "0",
                 "--noise-fraction", "0", "--workers", "1", "--out", str(tmp_path), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert list(result["per_task"]) == ["close_laptop"]
    manifest = load_manifest(tmp_path)
    assert manifest["family"] == "paper"
    assert manifest["training_tasks"] == [{"name": "close_laptop", "prompt": "close the laptop", "skill": "close_laptop"}]
    assert main(["sim", "dataset", "--tasks", "close_laptop", "--family", "generalist", "--episodes", "1",
                 "--out", str(tmp_path / "x")]) == 2
    assert "--tasks" in capsys.readouterr().err


def test_a_door_hinged_on_the_right_mirrors_the_left_one():
    base = next(t for t in training_family(8, 0, skills=("close_door",)))
    states, results = [], []
    for side in (1.0, -1.0):
        geometry = dataclasses.replace(base.geometry, hinge_side=side)
        door = CloseDoor(f"close_test_{int(side)}", "close the test cabinet", geometry, nominal_xy=(0.65, side * -0.2),
                         nominal_angle=1.2)
        env = TaskEnv(door, door.nominal_layout())
        try:
            env.reset()
            states.append((door.handle_position(env), door.door_angle(env), door.handle_gap(env)))
        finally:
            env.close()
        results.append(run_job(EpisodeJob(task=door, seed=0, spread=1.0, distractors=0, stream="train")).success)
    (left, angle_l, gap_l), (right, angle_r, gap_r) = states
    np.testing.assert_allclose(right, left * np.array([1.0, -1.0, 1.0]), atol=1e-9)
    assert angle_l == pytest.approx(angle_r) and gap_l == pytest.approx(gap_r)
    assert gap_l > 0.05, "the door starts open"
    assert results == [True, True]


def test_cli_lists_the_family(capsys):
    assert main(["sim", "tasks", "--family", "generalist", "--variants-per-skill", "2", "--family-seed", "4",
                 "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)["tasks"]
    assert listed == [t.describe() for t in training_family(2, 4)]
    assert {t["skill"] for t in listed} == set(DEFAULT_SKILLS)
    assert main(["sim", "tasks", "--json"]) == 0
    assert [t["name"] for t in json.loads(capsys.readouterr().out)["tasks"]] == list(TASK_CLASSES)


def test_cli_draws_the_family_by_default(tmp_path, capsys):
    assert main(["sim", "dataset", "--episodes", "1", "--variants-per-skill", "1", "--family-seed", "3",
                 "--max-distractors", "0", "--noise-fraction", "0", "--workers", "1", "--out", str(tmp_path),
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    manifest = load_manifest(tmp_path)
    assert manifest["family"] == "generalist"
    assert [t["name"] for t in manifest["training_tasks"]] == [t.name for t in training_family(1, 3)]
    assert set(result["per_skill"]) == set(DEFAULT_SKILLS)
    assert manifest["generation"]["family_seed"] == 3
