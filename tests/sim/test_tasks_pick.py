"""The pick-and-place tasks: banana on the plate, pick up the bear, bowl on the stove.

For each: the paper's prompt, the success check in both directions (from states set
by hand), seeded layout sampling, bad layouts, and the scripted expert really
solving a few seeded episodes with distractors.
"""
from __future__ import annotations

import numpy as np
import pytest

# Import the sim modules before anything imports mujoco: they select headless EGL.
from demodiffusion_core.sim.expert import run_plan
from demodiffusion_core.sim.task import OBJECT_STATE_DIM, Layout, Placement, TaskEnv
from demodiffusion_core.sim.tasks.banana_on_plate import BANANA, BananaOnPlate
from demodiffusion_core.sim.tasks.bowl_on_stove import BOWL, BowlOnStove
from demodiffusion_core.sim.tasks.pick_bear import BEAR, PickBear

import mujoco  # noqa: E402  (after the sim modules, see above)

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.ik import IKSolver

TASKS = [BananaOnPlate(), PickBear(), BowlOnStove()]
IDS = [t.name for t in TASKS]
PROMPTS = {
    "banana_on_plate": "pick and place the banana on the plate",
    "pick_bear": "pick up the bear doll",
    "bowl_on_stove": "pick and place the bowl on the stove",
}


@pytest.fixture(scope="module")
def solver() -> IKSolver:
    return IKSolver()


def make_env(task, layout: Layout | None = None) -> TaskEnv:
    env = TaskEnv(task, layout or task.nominal_layout())
    env.reset()
    return env


def put(env: TaskEnv, body: str, pos, yaw: float = 0.0, tilt: float = 0.0) -> None:
    """Set a free body's pose (yaw about z, then tilt about x), at rest, and forward."""
    qadr = env.model.joint(f"{body}_free").qposadr[0]
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]),
                       np.array([np.cos(tilt / 2), np.sin(tilt / 2), 0, 0]))
    env.data.qpos[qadr:qadr + 7] = [*pos, *quat]
    env.data.qvel[env.model.joint(f"{body}_free").dofadr[0]:][:6] = 0.0
    mujoco.mj_forward(env.model, env.data)


@pytest.mark.parametrize("task", TASKS, ids=IDS)
def test_prompt_and_description(task) -> None:
    assert task.prompt == PROMPTS[task.name]
    assert task.describe()["success_rule"]
    assert task.episode_seconds > 0


@pytest.mark.parametrize("task", TASKS, ids=IDS)
def test_initial_scene_is_not_a_success(task) -> None:
    for layout in (task.nominal_layout(), task.sample_layout(np.random.default_rng(0), distractors=2)):
        env = make_env(task, layout)
        state = env.observe().object_state
        assert state.shape == (OBJECT_STATE_DIM,) and np.all(np.isfinite(state))
        assert not env.success()


def test_banana_success_both_ways() -> None:
    task = BananaOnPlate()
    env = make_env(task)
    plate = task.plate_top_centre(env)
    put(env, BANANA, plate + [0.02, -0.01, 0.0], yaw=0.7)
    assert env.success()
    assert np.allclose(env.observe().object_state[7:10], plate)
    put(env, BANANA, plate + [0.0, 0.0, 0.05])  # hovering above the plate
    assert not env.success()
    put(env, BANANA, plate + [task.plate.radius + 0.03, 0.0, -task.plate.thickness])  # on the table beside it
    assert not env.success()


def test_bear_success_both_ways() -> None:
    task = PickBear()
    env = make_env(task)
    start = env.body_pose(BEAR)[:3, 3]
    put(env, BEAR, start + [0.0, 0.0, 0.08], yaw=np.pi)
    assert env.success()
    put(env, BEAR, start + [0.0, 0.0, 0.03], yaw=np.pi)  # barely off the table
    assert not env.success()
    put(env, BEAR, start + [0.0, 0.0, 0.04], yaw=np.pi, tilt=np.pi / 2)  # lying on its back, not lifted
    assert task.lowest_point(env) < 0.02
    assert not env.success()


def test_bowl_success_both_ways() -> None:
    task = BowlOnStove()
    env = make_env(task)
    top = task.stove_top_centre(env)
    put(env, BOWL, top + [0.03, 0.02, 0.002], yaw=0.3)
    assert env.success()
    put(env, BOWL, top + [0.0, 0.0, 0.01], tilt=np.deg2rad(35))  # tipped over on the stove
    assert not env.success()
    put(env, BOWL, top + [0.0, task.stove.size[1] / 2 + 0.02, -task.stove.size[2]])  # on the table beside it
    assert not env.success()


@pytest.mark.parametrize("task", TASKS, ids=IDS)
def test_layout_sampling_is_seeded(task) -> None:
    a = task.sample_layout(np.random.default_rng(7), distractors=2)
    b = task.sample_layout(np.random.default_rng(7), distractors=2)
    c = task.sample_layout(np.random.default_rng(8), distractors=2)
    assert a == b
    assert a != c
    assert len(a.distractors) == 2
    nominal = {p.name: np.array(p.pos) for p in task.nominal_layout().objects}
    for p in a.objects:  # within the evaluation region (+-5 cm at spread 1)
        assert np.all(np.abs(np.array(p.pos) - nominal[p.name]) <= 0.05 + 1e-9)
    still = task.sample_layout(np.random.default_rng(3), spread=0.0)
    assert still.objects == task.nominal_layout().objects


@pytest.mark.parametrize("task", TASKS, ids=IDS)
def test_bad_layouts_and_arguments_raise(task) -> None:
    good = task.nominal_layout()
    unknown = Layout((*good.objects, Placement("teapot", (0.3, 0.3, 0.0))))
    with pytest.raises(ValidationError, match="teapot"):
        TaskEnv(task, unknown)
    with pytest.raises(ValidationError, match="expected exactly"):
        task.additions(Layout(good.objects[1:] or (Placement("teapot", (0.3, 0.3, 0.0)),)))
    rng = np.random.default_rng(0)
    with pytest.raises(ValidationError, match="spread"):
        task.sample_layout(rng, spread=float("nan"))
    with pytest.raises(ValidationError, match="distractors"):
        task.sample_layout(rng, distractors=-1)


EXPERT_SEEDS = {"banana_on_plate": (0, 1, 2), "pick_bear": (0, 1, 2), "bowl_on_stove": (0, 1, 2)}


@pytest.mark.parametrize("task", TASKS, ids=IDS)
def test_expert_succeeds_with_distractors(task, solver) -> None:
    for seed in EXPERT_SEEDS[task.name]:
        env = make_env(task, task.sample_layout(np.random.default_rng(seed), distractors=2))
        plan = task.expert_plan(env)
        assert sum(k.duration for k in plan) <= task.episode_seconds
        record = run_plan(env, plan, solver)
        assert record.success, f"{task.name} seed {seed}"
