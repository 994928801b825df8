"""The teleop controller on the simulated Panda: clutch, dead-man stop, start check,
ramp, following a target (checked with pinocchio FK of the measured joints)."""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.model import HOME_Q, PandaModel
from demodiffusion_core.teleop.controller import (
    GELLO_RAMP_STEP,
    GELLO_START_MAX_JOINT_DELTA,
    OperatorInput,
    TeleopConfig,
    TeleopController,
)
from demodiffusion_core.teleop.loop import TeleopLoop

PERIOD = 1 / 15


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _loop(env, config: TeleopConfig | None = None) -> tuple[TeleopLoop, FakeClock]:
    clock = FakeClock()
    obs = env.reset(HOME_Q)
    return TeleopLoop(env, TeleopController(config or TeleopConfig()), obs, clock=clock), clock


def _run(loop: TeleopLoop, clock: FakeClock, n: int, target: np.ndarray | None = None, gripper: float = 0.0):
    steps = []
    for _ in range(n):
        if target is not None:
            loop.controller.push(OperatorInput(target, gripper, clock.now))
        steps.append(loop.step_once())
        clock.now += PERIOD
    return steps


def _shifted(pose: np.ndarray, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> np.ndarray:
    out = np.array(pose, dtype=np.float64)
    out[:3, 3] += [dx, dy, dz]
    return out


def test_gello_reference_numbers_are_the_defaults():
    c = TeleopConfig()
    assert (c.start_max_joint_delta, c.ramp_step) == (GELLO_START_MAX_JOINT_DELTA, GELLO_RAMP_STEP) == (0.8, 0.05)
    assert c.deadman_s == 0.5 and c.rate_hz == 15.0


def test_without_input_or_clutch_the_robot_holds_still(env):
    loop, clock = _loop(env)
    q0 = loop.obs.robot.q.copy()
    steps = _run(loop, clock, 5)
    assert all(s.command.state == "idle" and not s.command.action[:7].any() for s in steps)
    target = _shifted(loop.obs.robot.tcp_pose, dx=0.05)
    loop.controller.push(OperatorInput(target, 0.0, clock.now, clutch=False))
    steps = _run(loop, clock, 5)
    assert all(s.command.state == "idle" and not s.command.action[:7].any() for s in steps)
    assert np.abs(loop.obs.robot.q - q0).max() < 2e-3


def test_follows_a_held_target(env):
    loop, clock = _loop(env)
    model = PandaModel()
    target = _shifted(loop.obs.robot.tcp_pose, dx=0.06, dz=-0.04)
    steps = _run(loop, clock, 45, target)
    assert steps[-1].command.state == "engaged"
    tcp = model.fk(loop.obs.robot.q[None])[0]  # independent FK of the measured joints
    assert np.linalg.norm(tcp[:3, 3] - target[:3, 3]) < 5e-3
    # every command respects the engaged velocity limit
    vmax = model.limits.velocity * TeleopConfig().velocity_scale
    assert all(np.all(np.abs(s.command.action[:7]) <= vmax + 1e-9) for s in steps)


def test_dead_man_stop_after_half_a_second_without_input(env):
    loop, clock = _loop(env)
    start = loop.obs.robot.tcp_pose
    # a target moving away at 10 cm/s keeps the arm in motion ...
    moving = []
    for i in range(15):
        loop.controller.push(OperatorInput(_shifted(start, dx=0.1 * i * PERIOD), 0.0, clock.now))
        moving.append(loop.step_once())
        clock.now += PERIOD
    assert moving[-1].command.state == "engaged" and np.abs(moving[-1].after.robot.dq).max() > 0.05
    last_input = clock.now - PERIOD
    # ... then the input stops: the commands continue toward the last target until
    # 0.5 s have passed, then zero velocity.
    after = _run(loop, clock, 20)
    for s in after:
        age = s.sent_time - last_input
        if age > 0.5 + 1e-9:
            assert s.command.state == "deadman", (age, s.command.state)
            assert not s.command.action[:7].any()
        else:
            assert s.command.state == "engaged"
    assert np.abs(after[-1].after.robot.dq).max() < 0.02  # measured: the arm has stopped
    # fresh input re-engages only through the start check (ramp first)
    resume = _run(loop, clock, 1, loop.obs.robot.tcp_pose)
    assert resume[0].command.state in ("ramping", "engaged")


def test_start_check_refuses_a_far_target_and_never_moves(env):
    loop, clock = _loop(env)
    q0 = loop.obs.robot.q.copy()
    far = _shifted(loop.obs.robot.tcp_pose, dy=0.45, dz=-0.2)  # needs > 0.8 rad on a joint
    steps = _run(loop, clock, 10, far)
    assert all(s.command.state == "refused" for s in steps)
    assert "start check" in steps[0].command.message and "0.8 rad" in steps[0].command.message
    assert all(not s.command.action[:7].any() for s in steps)
    assert np.abs(loop.obs.robot.q - q0).max() < 2e-3


def test_start_check_refuses_an_unreachable_target(env):
    loop, clock = _loop(env)
    steps = _run(loop, clock, 3, _shifted(loop.obs.robot.tcp_pose, dx=1.5))
    assert steps[-1].command.state == "refused" and "unreachable" in steps[-1].command.message


def test_start_ramps_at_most_gello_step_per_period(env):
    loop, clock = _loop(env)
    near = _shifted(loop.obs.robot.tcp_pose, dx=0.12, dy=-0.1)  # passes the check, needs a ramp
    steps = _run(loop, clock, 40, near)
    states = [s.command.state for s in steps]
    assert states[0] == "ramping" and "engaged" in states
    first_engaged = states.index("engaged")
    assert set(states[:first_engaged]) == {"ramping"} and first_engaged >= 2
    for s in steps[:first_engaged]:
        assert np.abs(s.command.action[:7]).max() * PERIOD <= GELLO_RAMP_STEP + 1e-12
        assert np.abs(s.after.robot.q - s.before.robot.q).max() <= GELLO_RAMP_STEP + 0.01  # measured joints


def test_a_target_that_jumps_while_engaged_is_refused(env):
    loop, clock = _loop(env)
    start = loop.obs.robot.tcp_pose
    assert _run(loop, clock, 5, start)[-1].command.state == "engaged"
    jumped = _run(loop, clock, 2, _shifted(start, dy=0.45, dz=-0.2))
    assert all(s.command.state == "refused" and not s.command.action[:7].any() for s in jumped)


def test_gripper_follows_the_operator_binarized(env):
    loop, clock = _loop(env)
    pose = loop.obs.robot.tcp_pose
    steps = _run(loop, clock, 20, pose, gripper=0.7)
    assert steps[-1].command.action[7] == 1.0
    assert steps[-1].after.robot.gripper_opening < 0.3  # the fingers closed
    released = _run(loop, clock, 20, pose, gripper=0.2)
    assert released[-1].command.action[7] == 0.0 and released[-1].after.robot.gripper_opening > 0.9


def test_estop_stops_at_the_next_tick_for_good(env):
    loop, clock = _loop(env)
    start = loop.obs.robot.tcp_pose
    _run(loop, clock, 10, _shifted(start, dx=0.08))
    loop.controller.estop()
    steps = _run(loop, clock, 5, _shifted(start, dx=0.1))
    assert all(s.command.state == "estopped" and not s.command.action[:7].any() for s in steps)


@pytest.mark.parametrize("bad", [np.full((4, 4), np.nan), np.eye(3), np.diag([1.0, 1.0, -1.0, 1.0]),
                                 np.array([[1, 0.2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])])
def test_bad_target_poses_are_refused_with_the_reason(bad):
    with pytest.raises(ValidationError, match="tcp_pose"):
        OperatorInput(bad, 0.0, 0.0)


def test_assist_needs_a_policy():
    with pytest.raises(ValidationError, match="policy"):
        TeleopController(TeleopConfig(noise_level=0.2))


def _half_turned(pose: np.ndarray) -> np.ndarray:
    """The pose turned by pi about its own z (approach) axis, built here by hand."""
    turn = np.diag([-1.0, -1.0, 1.0, 1.0])
    return np.asarray(pose, dtype=np.float64) @ turn


def test_a_half_turned_target_is_followed_as_the_equivalent_grasp(env):
    """The robot's own TCP turned a half turn about the approach axis: the same grasp
    for a parallel gripper. Without the symmetry it needs joint 7 to turn by pi and the
    start check refuses; with it (the default) the controller engages at once on the
    twin nearer the arm, and FK of the measured joints has the target's approach axis
    and position with the finger axis reversed."""
    model = PandaModel()
    loop, clock = _loop(env, TeleopConfig(use_gripper_symmetry=False))
    turned = _shifted(_half_turned(loop.obs.robot.tcp_pose), dx=0.03)
    refused = _run(loop, clock, 3, turned)
    assert all(s.command.state == "refused" for s in refused) and "joint 7" in refused[0].command.message

    loop, clock = _loop(env)
    turned = _shifted(_half_turned(loop.obs.robot.tcp_pose), dx=0.03)
    steps = _run(loop, clock, 30, turned)
    assert steps[0].command.state in ("ramping", "engaged") and all(s.command.gripper_turned for s in steps)
    assert steps[-1].command.state == "engaged" and "half turn" in steps[-1].command.message
    tcp = model.fk(loop.obs.robot.q[None])[0]
    assert np.linalg.norm(tcp[:3, 3] - turned[:3, 3]) < 5e-3
    assert tcp[:3, 2] @ turned[:3, 2] > np.cos(np.radians(2.0))  # same approach axis
    assert tcp[:3, 0] @ turned[:3, 0] < -np.cos(np.radians(2.0))  # fingers the other way round


def test_an_unturned_target_is_not_turned(env):
    loop, clock = _loop(env)
    steps = _run(loop, clock, 10, _shifted(loop.obs.robot.tcp_pose, dy=0.03))
    assert steps[-1].command.state == "engaged" and not any(s.command.gripper_turned for s in steps)
