"""The articulated tasks: close the laptop, close the microwave.

Success checks in both directions (hinge set by hand), hinge physics (an idle lid or
door stays put, a closed one stays closed), layout determinism and ranges, the
scripted experts on seeded episodes with distractors, and bad input.
"""
from __future__ import annotations

import numpy as np
import pytest

# Import the sim modules before anything imports mujoco: they select headless EGL.
from demodiffusion_core.sim.task import OBJECT_STATE_DIM, Layout, Placement, TaskEnv, layout_to_dict
from demodiffusion_core.sim.expert import run_plan
from demodiffusion_core.sim.tasks.close_laptop import HINGE as LID_HINGE
from demodiffusion_core.sim.tasks.close_laptop import LAPTOP, LID, LID_ANGLE, CloseLaptop
from demodiffusion_core.sim.tasks.close_microwave import DOOR, DOOR_ANGLE, HANDLE_GAP, MICROWAVE, CloseMicrowave
from demodiffusion_core.sim.tasks.close_microwave import HINGE as DOOR_HINGE

import mujoco  # noqa: E402  (after the sim modules, see above)

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.ik import IKSolver

#: (task class, hinge joint, object name, angle parameter)
TASKS = [
    (CloseLaptop, LID_HINGE, LAPTOP, LID_ANGLE),
    (CloseMicrowave, DOOR_HINGE, MICROWAVE, DOOR_ANGLE),
]
IDS = ["close_laptop", "close_microwave"]


@pytest.fixture(scope="module")
def solver() -> IKSolver:
    return IKSolver()


def set_hinge(env: TaskEnv, joint: str, angle: float) -> None:
    env.data.qpos[env.model.joint(joint).qposadr[0]] = angle
    mujoco.mj_forward(env.model, env.data)


def test_prompts_are_the_papers() -> None:
    assert CloseLaptop.prompt == "close the laptop"
    assert CloseMicrowave.prompt == "close the microwave"
    for cls in (CloseLaptop, CloseMicrowave):
        info = cls().describe()
        assert set(info) == {"name", "prompt", "success_rule"} and info["success_rule"]


@pytest.mark.parametrize(("cls", "hinge", "obj", "param"), TASKS, ids=IDS)
def test_initial_state_is_open_and_not_a_success(cls, hinge, obj, param) -> None:
    task = cls()
    layout = task.nominal_layout()
    env = TaskEnv(task, layout)
    env.reset()
    assert env.joint_position(hinge) == pytest.approx(layout.param(param), abs=1e-9)
    assert not env.success()
    state = env.observe().object_state
    assert state.shape == (OBJECT_STATE_DIM,)
    assert state[10] == pytest.approx(layout.param(param), abs=1e-9)
    np.testing.assert_allclose(state[7:9], layout.placement(obj).pos[:2], atol=1e-9)  # goal: the body
    assert np.linalg.norm(state[3:7]) == pytest.approx(1.0)


def test_laptop_success_threshold_both_directions() -> None:
    task = CloseLaptop()
    env = TaskEnv(task, task.nominal_layout())
    env.reset()
    for degrees, expected in [(0.0, True), (5.0, True), (9.5, True), (10.5, False), (30.0, False), (105.0, False)]:
        set_hinge(env, LID_HINGE, np.radians(degrees))
        assert env.success() is expected, degrees


def test_microwave_success_threshold_both_directions() -> None:
    task = CloseMicrowave()
    env = TaskEnv(task, task.nominal_layout())
    env.reset()
    set_hinge(env, DOOR_HINGE, 0.0)
    assert task.handle_gap(env) == pytest.approx(0.0, abs=1e-6)  # shut: the handle side touches the body
    assert env.success()
    closed = task.geometry.closed_angle
    for angle, expected in [(0.5 * closed, True), (0.95 * closed, True), (1.05 * closed, False),
                            (np.radians(20.0), False), (np.radians(85.0), False)]:
        set_hinge(env, DOOR_HINGE, angle)
        assert env.success() is expected, np.degrees(angle)
        assert (task.handle_gap(env) < HANDLE_GAP) is expected


def test_shut_stop_is_a_contact_with_the_body() -> None:
    """Pushed past shut, the door and the lid meet their bodies (real contacts)."""
    for cls, hinge, obj, part in [(CloseLaptop, LID_HINGE, LAPTOP, LID), (CloseMicrowave, DOOR_HINGE, MICROWAVE, DOOR)]:
        task = cls()
        env = TaskEnv(task, task.nominal_layout())
        env.reset()
        set_hinge(env, hinge, np.radians(-0.5))
        m, d = env.model, env.data
        moving = m.body(part).id
        pairs = {frozenset((int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2]))) for c in d.contact[: d.ncon]}
        assert frozenset((moving, m.body(obj).id)) in pairs, obj


@pytest.mark.parametrize(("cls", "hinge", "obj", "param"), TASKS, ids=IDS)
def test_hinge_holds_where_left(cls, hinge, obj, param) -> None:
    """Dry friction: an idle open lid/door stays put; a closed one stays closed."""
    task = cls()
    for start in (task.nominal_layout().param(param), 0.0):
        layout = Layout(task.nominal_layout().objects, params=((param, start),))
        env = TaskEnv(task, layout)
        env.reset()
        for _ in range(30):  # 2 s
            env.step(np.zeros(8))
        assert env.joint_position(hinge) == pytest.approx(start, abs=np.radians(0.2))
    assert not TaskEnv(task, task.nominal_layout()).success()


@pytest.mark.parametrize(("cls", "hinge", "obj", "param"), TASKS, ids=IDS)
def test_layouts_are_deterministic_and_in_range(cls, hinge, obj, param) -> None:
    task = cls()
    a = task.sample_layout(np.random.default_rng(7), distractors=2)
    b = task.sample_layout(np.random.default_rng(7), distractors=2)
    c = task.sample_layout(np.random.default_rng(8), distractors=2)
    assert layout_to_dict(a) == layout_to_dict(b)
    assert layout_to_dict(a) != layout_to_dict(c)
    assert len(a.distractors) == 2
    nominal = task.nominal_layout()
    assert layout_to_dict(task.sample_layout(np.random.default_rng(3), spread=0.0)) == layout_to_dict(nominal)
    p0 = nominal.placement(obj)
    rng = np.random.default_rng(0)
    for _ in range(50):
        lay = task.sample_layout(rng, spread=1.0)
        p = lay.placement(obj)
        assert np.all(np.abs(np.subtract(p.pos[:2], p0.pos[:2])) <= task.position_range + 1e-12)
        assert abs(p.yaw - p0.yaw) <= task.yaw_range + 1e-12
        assert abs(lay.param(param) - nominal.param(param)) <= task.angle_range + 1e-12
    # The same layout compiles to the same initial state.
    e1, e2 = TaskEnv(task, a), TaskEnv(task, a)
    np.testing.assert_array_equal(e1.reset().object_state, e2.reset().object_state)


@pytest.mark.parametrize(("cls", "hinge", "obj", "param"), TASKS, ids=IDS)
def test_expert_succeeds_with_distractors(cls, hinge, obj, param, solver: IKSolver) -> None:
    task = cls()
    for seed in range(3):
        env = TaskEnv(task, task.sample_layout(np.random.default_rng(seed), spread=1.0, distractors=2))
        env.reset()
        assert not env.success()
        plan = task.expert_plan(env)
        assert sum(k.duration for k in plan) <= task.episode_seconds
        record = run_plan(env, plan, solver)
        assert record.success, (task.name, seed, np.degrees(env.joint_position(hinge)))
        assert np.all(np.isfinite(record.actions))


@pytest.mark.parametrize(("cls", "hinge", "obj", "param"), TASKS, ids=IDS)
def test_bad_input_raises(cls, hinge, obj, param) -> None:
    task = cls()
    rng = np.random.default_rng(0)
    for kwargs in ({"spread": -1.0}, {"spread": float("nan")}, {"distractors": -1}, {"distractors": 1.5}):
        with pytest.raises(ValidationError):
            task.sample_layout(rng, **kwargs)
    with pytest.raises(ValidationError):
        task.sample_layout(0)  # not a Generator
    nominal = task.nominal_layout()
    for angle in (-0.1, np.radians(170.0)):
        with pytest.raises(ValidationError):
            TaskEnv(task, Layout(nominal.objects, params=((param, angle),)))
    with pytest.raises(KeyError):
        task.additions(Layout((Placement("something_else", (0.5, 0.0, 0.0)),)))
