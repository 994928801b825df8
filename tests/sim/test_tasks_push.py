"""The sliding tasks: drag the basket, iron the curtain, wipe the table.

For each: the paper's prompt, the success check in both directions (from states set
by hand), seeded layout sampling, bad layouts and arguments, and the scripted expert
really solving a few seeded episodes with distractors.
"""
from __future__ import annotations

import numpy as np
import pytest

# Import the sim modules before anything imports mujoco: they select headless EGL.
from demodiffusion_core.sim.expert import run_plan
from demodiffusion_core.sim.task import OBJECT_STATE_DIM, Layout, Placement, TaskEnv
from demodiffusion_core.sim.tasks.drag_basket import BASKET, RIGHT, DragBasket
from demodiffusion_core.sim.tasks.iron_right import CURTAIN, IRON, IronRight, rectangles_overlap
from demodiffusion_core.sim.tasks.wipe_table import TISSUE, WipeTable

import mujoco  # noqa: E402  (after the sim modules, see above)

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.ik import IKSolver

TASKS = [DragBasket(), IronRight(), WipeTable()]
IDS = [t.name for t in TASKS]
PROMPTS = {
    "drag_basket": "drag the basket to the right",
    "iron_right": "move the ironing machine to the right",
    "wipe_table": "wipe the table",
}
#: The task's own free bodies (their placement's pos and yaw are sampled).
MOVABLE = {"drag_basket": BASKET, "iron_right": IRON, "wipe_table": TISSUE}


@pytest.fixture(scope="module")
def solver() -> IKSolver:
    return IKSolver()


def make_env(task, layout: Layout | None = None) -> TaskEnv:
    env = TaskEnv(task, layout or task.nominal_layout())
    env.reset()
    return env


def put(env: TaskEnv, body: str, pos, yaw: float = 0.0, tilt: float = 0.0) -> None:
    """Set a free body's pose (yaw about z, then tilt about x), at rest, and forward."""
    joint = env.model.joint(f"{body}_free")
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]),
                       np.array([np.cos(tilt / 2), np.sin(tilt / 2), 0, 0]))
    env.data.qpos[joint.qposadr[0]:joint.qposadr[0] + 7] = [*pos, *quat]
    env.data.qvel[joint.dofadr[0]:joint.dofadr[0] + 6] = 0.0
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
        assert state[-1] == 0.0  # no articulation
        assert not env.success()


def test_basket_success_both_ways() -> None:
    task = DragBasket()
    env = make_env(task)
    start = task.start_position(env)
    assert np.allclose(env.observe().object_state[7:10], start + task.drag_distance * RIGHT)
    put(env, BASKET, start + 0.15 * RIGHT, yaw=0.2)
    assert env.success()
    put(env, BASKET, start + 0.08 * RIGHT)  # not far enough
    assert not env.success()
    put(env, BASKET, start - 0.20 * RIGHT)  # dragged to the left
    assert not env.success()
    put(env, BASKET, start + 0.20 * RIGHT + [0.0, 0.0, 0.05], tilt=np.deg2rad(60))  # tipped over
    assert not env.success()
    put(env, BASKET, start + 0.20 * RIGHT + [0.0, 0.0, 0.10])  # held in the air
    assert not env.success()


def test_iron_success_both_ways() -> None:
    task = IronRight()
    env = make_env(task)
    curtain = task.goal_position(env)
    put(env, IRON, curtain, yaw=0.4)
    assert env.success()
    assert np.allclose(env.observe().object_state[7:10], curtain)
    half_curtain_y = task.curtain_size[1] / 2
    half_iron_y = task.geometry.base[1] / 2
    put(env, IRON, curtain + [0.0, half_curtain_y + half_iron_y - 0.01, 0.0])  # 1 cm over the edge
    assert env.success()
    put(env, IRON, curtain + [0.0, half_curtain_y + half_iron_y + 0.01, 0.0])  # 1 cm short of it
    assert not env.success()
    put(env, IRON, curtain + [0.0, 0.0, 0.06])  # held above the curtain
    assert not env.success()
    put(env, IRON, curtain + [0.0, 0.0, 0.06], tilt=np.pi)  # upside down on it
    assert not env.success()


def test_curtain_is_a_visible_patch_that_collides_with_nothing() -> None:
    env = make_env(IronRight())
    geom = env.model.geom(f"{CURTAIN}_geom")  # kept by the compiler (not a pure visual geom)
    others = [i for i in range(env.model.ngeom) if i != geom.id]
    for i in others:  # no collision pair with any other geom
        assert not (env.model.geom_contype[geom.id] & env.model.geom_conaffinity[i])
        assert not (env.model.geom_contype[i] & env.model.geom_conaffinity[geom.id])


def test_rectangles_overlap() -> None:
    square = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    assert rectangles_overlap(square, square + [1.5, 0.0])
    assert not rectangles_overlap(square, square + [2.5, 0.0])
    turned = np.array([[0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]]) * np.sqrt(2)  # a diamond
    assert not rectangles_overlap(square, turned + [2.6, 2.6])  # corner to corner, apart
    assert rectangles_overlap(square, turned + [2.0, 0.0])


def test_tissue_success_both_ways() -> None:
    task = WipeTable()
    env = make_env(task)
    start = task.start_position(env)
    put(env, TISSUE, start + np.asarray(task.stroke), yaw=0.5)
    assert env.success()
    assert np.allclose(env.observe().object_state[7:10], start + np.asarray(task.stroke))
    put(env, TISSUE, start + [0.12, 0.0, 0.0], tilt=np.pi)  # wiped forward, landed face down
    assert env.success()
    put(env, TISSUE, start + [0.0, -0.05, 0.0])  # a nudge, not a stroke
    assert not env.success()
    put(env, TISSUE, start + [0.0, -0.20, 0.06])  # carried off the table top
    assert not env.success()
    put(env, TISSUE, start + [0.0, -0.20, 0.03], tilt=np.pi / 2)  # standing on edge
    assert not env.success()


@pytest.mark.parametrize("task", TASKS, ids=IDS)
def test_layout_sampling_is_seeded(task) -> None:
    a = task.sample_layout(np.random.default_rng(7), distractors=2)
    b = task.sample_layout(np.random.default_rng(7), distractors=2)
    c = task.sample_layout(np.random.default_rng(8), distractors=2)
    assert a == b
    assert a != c
    assert len(a.distractors) == 2
    nominal = {p.name: p for p in task.nominal_layout().objects}
    moved = a.placement(MOVABLE[task.name])
    home = nominal[moved.name]
    assert np.all(np.abs(np.array(moved.pos) - home.pos) <= 0.05 + 1e-9)  # the +-5 cm region at spread 1
    assert abs(moved.yaw - home.yaw) <= 0.3 + 1e-9
    still = task.sample_layout(np.random.default_rng(3), spread=0.0)
    assert still.objects == task.nominal_layout().objects
    wide = task.sample_layout(np.random.default_rng(7), spread=2.0, distractors=3)
    assert len(wide.distractors) == 3


@pytest.mark.parametrize("task", TASKS, ids=IDS)
def test_bad_layouts_and_arguments_raise(task) -> None:
    good = task.nominal_layout()
    unknown = Layout((*good.objects, Placement("teapot", (0.3, 0.3, 0.0))))
    with pytest.raises(ValidationError, match="teapot"):
        TaskEnv(task, unknown)
    with pytest.raises(ValidationError, match="expected exactly"):
        task.additions(Layout(good.objects[1:] or (Placement("teapot", (0.3, 0.3, 0.0)),)))
    rng = np.random.default_rng(0)
    for spread in (float("nan"), -1.0, 100.0):
        with pytest.raises(ValidationError, match="spread"):
            task.sample_layout(rng, spread=spread)
    for count in (-1, 1.5, True):
        with pytest.raises(ValidationError, match="distractors"):
            task.sample_layout(rng, distractors=count)


@pytest.mark.parametrize("task", TASKS, ids=IDS)
def test_expert_succeeds_with_distractors(task, solver) -> None:
    for seed in (0, 1, 2):
        env = make_env(task, task.sample_layout(np.random.default_rng(seed), distractors=2))
        plan = task.expert_plan(env)
        assert sum(k.duration for k in plan) <= task.episode_seconds
        record = run_plan(env, plan, solver)
        assert record.success, f"{task.name} seed {seed}"
        assert len(record.actions) <= task.episode_seconds * env.robot.config.control_hz
