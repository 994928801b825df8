"""The one safety layer, driven with hostile commands. A recording robot stands behind
it, so every test shows exactly what reached the robot; FK references come from an
independent pinocchio model of the same URDF."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.model import HOME_Q, PandaModel
from demodiffusion_core.robot.safety import (
    FRANKA_JOINT_ACCELERATION,
    CommandLimiter,
    EmergencyStopError,
    SafetyLayer,
    SafetyLimits,
    WorkspaceBox,
    find_safety_layer,
)

RATE = 15.0
DT = 1.0 / RATE


class RecordingArm:
    """A kinematic arm: q += v / rate exactly; records every action it receives."""

    def __init__(self, q: np.ndarray = HOME_Q) -> None:
        self.q = np.array(q, dtype=float)
        self.received: list[np.ndarray] = []
        self.halts = 0

    def reset(self, q: np.ndarray | None = None) -> "RecordingArm":
        self.q = np.array(HOME_Q if q is None else q, dtype=float)
        return self

    def step(self, action: np.ndarray) -> "RecordingArm":
        self.received.append(np.array(action))
        self.q = self.q + action[:7] * DT
        return self

    def halt(self) -> None:
        self.halts += 1

    def success(self) -> bool:
        return False


@pytest.fixture(scope="module")
def panda() -> PandaModel:
    return PandaModel()


def make_layer(panda: PandaModel, q0: np.ndarray = HOME_Q, **limits) -> tuple[SafetyLayer, RecordingArm]:
    urdf = panda.limits
    safety = SafetyLimits(lower=urdf.lower, upper=urdf.upper, velocity=urdf.velocity, **limits)
    arm = RecordingArm(q0)
    layer = SafetyLayer(arm, CommandLimiter(safety, PandaModel(), RATE))
    layer.reset(q0)
    return layer, arm


def tcp(panda: PandaModel, q: np.ndarray) -> np.ndarray:
    return panda.fk(q)[:3, 3]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_commands_are_refused_and_nothing_reaches_the_robot(panda, bad) -> None:
    layer, arm = make_layer(panda)
    action = np.zeros(8)
    action[2] = bad
    with pytest.raises(ValidationError, match="non-finite value"):
        layer.step(action)
    assert arm.received == [] and layer.refused == 1


def test_50_rad_per_s_is_brought_to_the_velocity_and_acceleration_limits(panda) -> None:
    layer, arm = make_layer(panda, workspace=WorkspaceBox((-2, -2, -2), (2, 2, 2)), table_z=-3.0, max_tcp_speed=100.0)
    vmax, amax = panda.limits.velocity, np.array(FRANKA_JOINT_ACCELERATION)
    reports = []
    for _ in range(6):
        layer.step(np.r_[np.full(7, 50.0), 0.0])
        reports.append(layer.last_report.limited)
    sent = np.array(arm.received)[:, :7]
    assert np.all(np.abs(sent) <= vmax + 1e-9)
    steps = np.diff(np.vstack([np.zeros(7), sent]), axis=0)
    assert np.all(np.abs(steps) <= amax * DT + 1e-9)  # from rest, at most a_max per second
    assert sent[0] == pytest.approx(amax * DT)  # first period: exactly the acceleration limit
    assert reports[0] == ("velocity", "acceleration") and reports[-1] == ("velocity",)  # at the limit by then
    assert sent[-1] == pytest.approx(vmax)


@pytest.mark.parametrize("joint", range(7))
def test_joints_driven_past_their_limits_stop_inside_the_margin(panda, joint) -> None:
    layer, arm = make_layer(panda, workspace=WorkspaceBox((-2, -2, -2), (2, 2, 2)), table_z=-3.0, max_tcp_speed=100.0)
    lo, hi, margin = panda.limits.lower[joint], panda.limits.upper[joint], layer.limits.joint_margin
    for direction in (1.0, -1.0):
        layer.reset(HOME_Q)
        action = np.zeros(8)
        action[joint] = 50.0 * direction
        for _ in range(90):  # 6 s at full command
            layer.step(action)
            assert lo + margin - 1e-9 <= arm.q[joint] <= hi - margin + 1e-9
        assert arm.q[joint] == pytest.approx(hi - margin if direction > 0 else lo + margin, abs=0.02)


def test_a_reset_past_the_joint_limits_is_refused(panda) -> None:
    layer, arm = make_layer(panda)
    q = HOME_Q.copy()
    q[3] = 0.3
    with pytest.raises(ValidationError, match="joint 4 = 0.3000 rad"):
        layer.reset(q)


def test_a_tcp_driven_into_the_table_stops_above_it(panda) -> None:
    """Full-speed joint commands that dive the TCP into the table (z = 0): the TCP,
    by independent FK of the joints the robot received, stays above the floor."""
    layer, arm = make_layer(panda, workspace=WorkspaceBox((-2, -2, -2), (2, 2, 2)), table_z=0.0)
    down = np.zeros(8)
    down[1], down[3] = 3.0, 3.0  # shoulder forward, elbow open: the hand sweeps down and out
    z = []
    for _ in range(60):
        layer.step(down)
        z.append(tcp(panda, arm.q)[2])
    floor = layer.limits.table_z + layer.limits.floor_clearance
    assert min(z) >= floor - 0.002  # the exact-FK net's tolerance
    assert min(z) < floor + 0.01  # it did reach the floor: the test drove it there
    assert "workspace" in layer.last_report.limited


def test_the_tcp_speed_is_capped(panda) -> None:
    layer, arm = make_layer(panda, workspace=WorkspaceBox((-2, -2, -2), (2, 2, 2)), table_z=-3.0, max_tcp_speed=0.25)
    before = tcp(panda, arm.q)
    speeds = []
    for _ in range(20):
        layer.step(np.r_[0.0, 1.5, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
        after = tcp(panda, arm.q)
        speeds.append(np.linalg.norm(after - before) / DT)
        before = after
    assert max(speeds) <= 0.25 * 1.02  # the prediction is linear over one period
    assert max(speeds) > 0.2


def test_estop_halts_a_real_arm_and_nothing_more_reaches_it_until_released(panda) -> None:
    layer, arm = make_layer(panda)
    layer.step(np.r_[np.full(7, 0.3), 1.0])
    layer.estop("test")
    assert arm.halts == 1  # the robot was told to stop at once
    for _ in range(3):
        with pytest.raises(EmergencyStopError, match="test"):
            layer.step(np.r_[np.full(7, 2.0), 0.0])
    assert len(arm.received) == 1 and arm.halts == 4  # halted again each time; no motion sent
    assert list(layer.last_report.sent) == [0.0] * 7 + [1.0] and layer.last_report.limited == ("estop",)
    with pytest.raises(EmergencyStopError):
        layer.reset(HOME_Q)
    layer.release_estop()
    layer.step(np.r_[np.full(7, 2.0), 0.0])
    assert np.all(np.abs(arm.received[-1][:7]) <= np.array(FRANKA_JOINT_ACCELERATION) * DT + 1e-9)  # from rest


class ArmWithoutHalt(RecordingArm):
    """A simulated arm: it only moves inside step, so it has nothing to halt."""

    halt = None


def test_estop_sends_zero_velocity_to_an_arm_that_cannot_halt(panda) -> None:
    urdf = panda.limits
    arm = ArmWithoutHalt()
    layer = SafetyLayer(arm, CommandLimiter(SafetyLimits(urdf.lower, urdf.upper, urdf.velocity), PandaModel(), RATE))
    layer.reset(HOME_Q)
    layer.step(np.r_[np.full(7, 0.3), 1.0])
    layer.estop("test")
    for _ in range(3):
        with pytest.raises(EmergencyStopError):
            layer.step(np.r_[np.full(7, 2.0), 0.0])
    assert [list(a) for a in arm.received[1:]] == [[0.0] * 7 + [1.0]] * 3  # zero velocity; gripper held


def test_estop_from_another_thread_during_a_command_stream(panda) -> None:
    layer, arm = make_layer(panda)
    errors: list[BaseException] = []

    def stream() -> None:
        try:
            for _ in range(10_000):
                layer.step(np.r_[np.full(7, 0.1), 0.0])
        except EmergencyStopError as exc:
            errors.append(exc)

    thread = threading.Thread(target=stream)
    thread.start()
    while len(arm.received) < 20:
        time.sleep(0.001)
    layer.estop("operator")
    thread.join(timeout=10)
    assert errors and not thread.is_alive()
    assert arm.halts >= 2  # at the e-stop, and again at the stream's next command


def test_the_watchdog_halts_a_realtime_robot_when_commands_stop(panda) -> None:
    urdf = panda.limits
    arm = RecordingArm()
    layer = SafetyLayer(arm, CommandLimiter(SafetyLimits(urdf.lower, urdf.upper, urdf.velocity), PandaModel(), RATE),
                        realtime=True, watchdog_periods=2.0)
    layer.reset(HOME_Q)
    try:
        for _ in range(5):  # a steady stream: no halt
            layer.step(np.r_[np.full(7, 0.1), 0.0])
            time.sleep(DT / 2)
        assert arm.halts == 0
        deadline = time.monotonic() + 5.0
        while arm.halts == 0 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert arm.halts == 1 and layer.watchdog_stops == 1
    finally:
        layer.close()


def test_find_safety_layer_and_attribute_passthrough(panda) -> None:
    layer, arm = make_layer(panda)
    assert find_safety_layer(layer) is layer
    assert layer.halts == 0  # read from the wrapped robot
    with pytest.raises(TypeError, match="no safety layer"):
        find_safety_layer(arm)


def test_the_simulator_goes_through_the_same_layer() -> None:
    from demodiffusion_core.sim.robot import SimRobot
    from demodiffusion_core.sim.scene import build_scene

    with SimRobot(build_scene()) as sim:
        sim.reset(HOME_Q)
        assert isinstance(sim.safety, SafetyLayer)
        applied = sim.step(np.r_[np.full(7, 50.0), 0.0])
        assert applied[:7] == pytest.approx(np.array(FRANKA_JOINT_ACCELERATION) * DT)
        sim.safety.estop("test")
        q = sim.observe().q
        with pytest.raises(EmergencyStopError):
            sim.step(np.r_[np.full(7, 1.0), 0.0])
        assert sim.safety.last_report.sent[:7] == pytest.approx(np.zeros(7))
        assert np.abs(sim.observe().q - q).max() < 0.02  # held (the previous command's lag settles)
