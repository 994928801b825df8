"""The MuJoCo scene and `SimRobot`: kinematics against pinocchio, the action
interface's limits, rendering, and a real grasp-and-lift of the 4 cm test box."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

# Import the sim modules before anything imports mujoco: they select headless EGL.
from demodiffusion_core.sim.robot import SimRobot, SimRobotConfig, WorkspaceBox
from demodiffusion_core.sim.scene import (
    ARM_ACTUATORS,
    CAPTURE_CAMERAS,
    FINGER_ACTUATORS,
    POLICY_CAMERAS,
    TEST_BOX,
    SceneConfig,
    TableConfig,
    add_free_box,
    add_test_box,
    build_scene,
)

import mujoco  # noqa: E402  (after the sim modules, see above)

from demodiffusion_core.robot.model import HOME_Q, PandaModel

TOP_DOWN = np.diag([1.0, -1.0, -1.0])  # TCP z pointing at the table, fingers along world y
NO_WORKSPACE = SimRobotConfig(workspace=WorkspaceBox((-2.0, -2.0, -2.0), (2.0, 2.0, 2.0)))


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return build_scene(additions=(add_test_box,))


@pytest.fixture(scope="module")
def panda() -> PandaModel:
    return PandaModel()


@pytest.fixture()
def robot(model: mujoco.MjModel) -> SimRobot:
    with SimRobot(model) as sim:
        yield sim


def servo(panda: PandaModel, q: np.ndarray, position: np.ndarray, gain: float = 4.0, max_speed: float = 0.4) -> np.ndarray:
    """Joint velocities (7,) rad/s moving the TCP toward `position` (3,) m, pointing down.

    A Jacobian servo on pinocchio's model: twist = gain * log6(T^-1 T_goal) in the
    TCP frame, its linear part capped at `max_speed` m/s, then damped least squares.
    """
    placement, jac = panda.tcp_placement_and_jacobian(q)
    twist = gain * pin.log6(placement.actInv(pin.SE3(TOP_DOWN, np.asarray(position, float)))).vector
    twist *= min(1.0, max_speed / max(np.linalg.norm(twist[:3]), 1e-9))
    return jac.T @ np.linalg.solve(jac @ jac.T + 1e-3 * np.eye(6), twist)


def drive(sim: SimRobot, panda: PandaModel, position: np.ndarray, closing: float, steps: int) -> np.ndarray:
    """Servo for `steps` control steps; return the (steps, 3) TCP positions seen."""
    seen = []
    for _ in range(steps):
        sim.step(np.append(servo(panda, sim.observe().q, position), closing))
        seen.append(sim.observe().tcp_pose[:3, 3].copy())
    return np.array(seen)


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


# ------------------------------------------------------------------ the scene


def test_scene_has_actuators_cameras_gravcomp_and_table(model: mujoco.MjModel) -> None:
    names = [model.actuator(i).name for i in range(model.nu)]
    assert names == [*ARM_ACTUATORS, *FINGER_ACTUATORS]
    cameras = {model.camera(i).name for i in range(model.ncam)}
    assert cameras == {*POLICY_CAMERAS, *CAPTURE_CAMERAS}
    panda_bodies = [i for i in range(model.nbody) if model.body(i).name.startswith("panda_")]
    assert len(panda_bodies) == 13 and np.all(model.body_gravcomp[panda_bodies] == 1.0)
    assert model.neq == 1 and model.eq_type[0] == mujoco.mjtEq.mjEQ_JOINT  # finger coupling
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    top = data.geom("table_top").xpos[2] + model.geom("table_top").size[2]
    assert top == pytest.approx(SceneConfig().table.top_z)


def test_additions_add_bodies_and_the_table_height_is_a_parameter() -> None:
    top = 0.1

    def add_crate(spec: mujoco.MjSpec, config: SceneConfig) -> None:
        add_free_box(spec, "crate", (0.1, 0.1, 0.06), (0.45, 0.2, config.table.top_z + 0.03), mass=0.3)

    model = build_scene(SceneConfig(table=TableConfig(top_z=top)), additions=(add_test_box, add_crate))
    data = mujoco.MjData(model)
    for _ in range(450):  # 1 s: both boxes settle on the raised table, not below it
        mujoco.mj_step(model, data)
    assert data.body("crate").xpos[2] == pytest.approx(top + 0.03, abs=2e-3)
    assert data.body(TEST_BOX).xpos[2] == pytest.approx(top + 0.02, abs=2e-3)


def test_robot_holds_still_under_gravity_with_no_command(robot: SimRobot) -> None:
    robot.reset(HOME_Q)
    for _ in range(30):  # 2 s of zero velocity
        robot.step(np.zeros(8))
    assert np.abs(robot.observe().q - HOME_Q).max() < 1e-3


# ------------------------------------------------------------------ kinematics


def test_tcp_pose_matches_pinocchio_fk(robot: SimRobot, panda: PandaModel) -> None:
    rng = np.random.default_rng(7)
    lo, hi = panda.limits.lower + 0.05, panda.limits.upper - 0.05
    for _ in range(8):
        obs = robot.reset(rng.uniform(lo, hi))
        expected = panda.fk(obs.q)
        assert np.linalg.norm(obs.tcp_pose[:3, 3] - expected[:3, 3]) < 1e-3
        assert rotation_angle_deg(obs.tcp_pose[:3, :3], expected[:3, :3]) < 0.5


def test_tcp_pose_stays_consistent_with_q_after_steps(robot: SimRobot, panda: PandaModel) -> None:
    rng = np.random.default_rng(3)
    robot.reset(HOME_Q)
    for _ in range(6):
        robot.step(np.append(rng.uniform(-0.5, 0.5, 7), 0.0))
        obs = robot.observe()
        expected = panda.fk(obs.q)
        assert np.linalg.norm(obs.tcp_pose[:3, 3] - expected[:3, 3]) < 1e-3
        assert rotation_angle_deg(obs.tcp_pose[:3, :3], expected[:3, :3]) < 0.5


# ------------------------------------------------------------------ action limits


def test_joint_velocity_is_clipped_at_the_urdf_limit(model: mujoco.MjModel, panda: PandaModel) -> None:
    limit = panda.limits.velocity
    with SimRobot(model, NO_WORKSPACE) as sim:
        sim.reset(HOME_Q)
        action = np.zeros(8)
        action[0], action[5] = 10.0, -10.0
        for _ in range(3):  # the acceleration limit ramps up (15 and 20 rad/s^2: 3 and 2 periods)
            sim.step(action)
        q0 = sim.observe().q
        steps = 5
        for _ in range(steps):
            applied = sim.step(action)
        obs = sim.observe()
    assert applied[0] == pytest.approx(limit[0]) and applied[5] == pytest.approx(-limit[5])
    mean_velocity = (obs.q - q0) / (steps * sim.control_period)
    assert mean_velocity[0] == pytest.approx(limit[0], rel=0.03)
    assert mean_velocity[5] == pytest.approx(-limit[5], rel=0.03)


def test_velocity_below_the_limit_is_tracked(model: mujoco.MjModel) -> None:
    with SimRobot(model, NO_WORKSPACE) as sim:
        q0 = sim.reset(HOME_Q).q
        action = np.zeros(8)
        action[3] = 0.5
        for _ in range(6):
            applied = sim.step(action)
        for _ in range(4):  # stop: the arm settles where the commands add up to
            sim.step(np.zeros(8))
        moved = sim.observe().q - q0
    assert applied[3] == pytest.approx(0.5)
    assert moved[3] == pytest.approx(0.5 * 6 * sim.control_period, abs=2e-3)
    assert np.abs(np.delete(moved, 3)).max() < 2e-3


@pytest.mark.parametrize("joint", range(7))
def test_joint_position_limits_hold(model: mujoco.MjModel, panda: PandaModel, joint: int) -> None:
    lo, hi = panda.limits.lower[joint], panda.limits.upper[joint]
    with SimRobot(model, NO_WORKSPACE) as sim:
        for direction in (1.0, -1.0):
            sim.reset(HOME_Q)
            action = np.zeros(8)
            action[joint] = 10.0 * direction
            seen = []
            for _ in range(45):  # 3 s at full speed toward the limit
                sim.step(action)
                seen.append(sim.observe().q[joint])
            assert lo - 1e-3 <= min(seen) and max(seen) <= hi + 1e-3


@pytest.mark.parametrize(
    ("goal", "axis"),
    [((0.55, 0.15, -0.10), 2), ((0.50, -0.60, 0.20), 1)],
    ids=["floor", "side-wall"],
)
def test_tcp_stays_in_the_workspace_and_slides_along_it(model: mujoco.MjModel, panda: PandaModel, goal: tuple, axis: int) -> None:
    box = WorkspaceBox((0.2, -0.3, 0.05), (0.7, 0.3, 0.6))
    with SimRobot(model, SimRobotConfig(workspace=box)) as sim:
        sim.reset(HOME_Q)
        seen = drive(sim, panda, np.array(goal), closing=0.0, steps=45)
    outside = np.maximum(np.asarray(box.lower) - seen, seen - np.asarray(box.upper)).max()
    assert outside < 5e-3
    assert abs(seen[-1, axis] - np.clip(goal, box.lower, box.upper)[axis]) < 3e-3  # at the wall
    assert np.linalg.norm(seen[-1] - np.clip(goal, box.lower, box.upper)) < 0.015  # slid along it


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(7), r"shape \(7,\), expected \(8,\)"),
        (np.zeros((1, 8)), r"shape \(1, 8\), expected \(8,\)"),
        (np.array([np.nan] + [0.0] * 7), "non-finite value nan at index 0"),
        (np.array([0.0] * 6 + [np.inf, 0.0]), "non-finite value inf at index 6"),
        (np.array([0.0] * 7 + [1.5]), r"gripper closing 1.5 .*\[0, 1\]"),
        ("fast", "cannot be read as float64"),
    ],
    ids=["short", "2d", "nan", "inf", "gripper-range", "string"],
)
def test_bad_actions_raise(robot: SimRobot, action: object, message: str) -> None:
    robot.reset(HOME_Q)
    before = robot.data.qpos.copy()
    with pytest.raises(ValueError, match=message):
        robot.step(action)
    assert np.array_equal(robot.data.qpos, before)  # nothing was simulated


def test_reset_rejects_a_q_outside_the_joint_limits(robot: SimRobot) -> None:
    q = HOME_Q.copy()
    q[3] = 0.5  # joint 4's range is [-3.0718, -0.0698]
    with pytest.raises(ValueError, match="panda_joint4"):
        robot.reset(q)


def test_gripper_closes_and_opens(robot: SimRobot) -> None:
    assert robot.reset(HOME_Q).gripper_opening == pytest.approx(1.0, abs=1e-6)
    for _ in range(6):
        robot.step(np.append(np.zeros(7), 1.0))
    assert robot.observe().gripper_opening < 0.02
    for _ in range(6):
        robot.step(np.append(np.zeros(7), 0.25))
    assert robot.observe().gripper_opening == pytest.approx(0.75, abs=0.02)


# ------------------------------------------------------------------ rendering


@pytest.mark.parametrize("camera", [*POLICY_CAMERAS, *CAPTURE_CAMERAS])
def test_render_returns_a_real_image(robot: SimRobot, camera: str) -> None:
    robot.reset(HOME_Q)
    image = robot.render(camera, 320, 240)
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8
    assert image.std() > 10.0  # not a constant (black or cleared) frame


def test_render_shows_the_current_state(robot: SimRobot) -> None:
    robot.reset(HOME_Q)
    before = robot.render("exterior", 160, 120).astype(int)
    box = robot.model.joint(f"{TEST_BOX}_free").qposadr[0]
    robot.data.qpos[box:box + 3] = [0.3, -0.3, 0.02]
    mujoco.mj_forward(robot.model, robot.data)
    after = robot.render("exterior", 160, 120).astype(int)
    assert np.abs(after - before).sum(axis=-1).astype(bool).sum() > 20  # the box moved on screen


def test_render_rejects_unknown_cameras_and_oversized_images(robot: SimRobot) -> None:
    with pytest.raises(ValueError, match="camera_name: 'nope', expected one of"):
        robot.render("nope")
    with pytest.raises(ValueError, match="image size"):
        robot.render("wrist", 5000, 100)


# ------------------------------------------------------------------ grasping


@pytest.mark.parametrize("closing", [1.0, 0.0], ids=["closed-lifts", "open-leaves"])
def test_scripted_grasp_and_lift_of_the_test_box(robot: SimRobot, panda: PandaModel, closing: float) -> None:
    robot.reset(HOME_Q)
    start = robot.data.body(TEST_BOX).xpos.copy()
    drive(robot, panda, start + [0.0, 0.0, 0.12], 0.0, 30)  # above the box
    drive(robot, panda, start, 0.0, 25)  # TCP at the box centre, fingers around it
    drive(robot, panda, start, closing, 8)  # squeeze
    drive(robot, panda, start + [0.0, 0.0, 0.25], closing, 45)  # lift 25 cm and hold
    box, tcp = robot.data.body(TEST_BOX).xpos, robot.observe().tcp_pose[:3, 3]
    rise = box[2] - start[2]
    if closing == 1.0:
        assert rise > 0.10
        assert np.linalg.norm(box - tcp) < 0.015  # still between the fingers
        assert 0.4 < robot.observe().gripper_opening < 0.52  # held open by the 4 cm box
    else:
        assert rise < 0.01
