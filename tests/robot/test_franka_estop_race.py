"""An e-stop that lands while a Franka step waits for its control period sends nothing.

The race CI caught on franky-sim: the stream thread had passed the safety layer's
e-stop check and was waiting for the period boundary inside the arm's `step` when the
operator's e-stop halted the robot; the motion then went out after the halt and the arm
kept moving. These tests drive `_FrankyArm` behind the real `SafetyLayer` with a fake
franky robot whose clock the test advances by hand, so the interleaving is exact (no
simulator, no timing)."""
from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("franky", reason="franky-control is not installed (the 'franky' extra)")

from demodiffusion_core.robot.franka import FrankaConfig, FrankaRobot, _FrankyArm  # noqa: E402
from demodiffusion_core.robot.model import HOME_Q, PandaModel  # noqa: E402
from demodiffusion_core.robot.safety import CommandLimiter, SafetyLayer, SafetyLimits  # noqa: E402


class FakeFrankyRobot:
    """The franky `Robot` calls `_FrankyArm` makes, recorded in order; its clock
    (`state.time`) moves only when the test sets `now`."""

    def __init__(self) -> None:
        self.now = 0.0
        self.calls: list[str] = []
        self.reads = 0

    @property
    def state(self) -> SimpleNamespace:
        self.reads += 1
        return SimpleNamespace(time=SimpleNamespace(to_sec=lambda: self.now), q=HOME_Q.copy(), dq=np.zeros(7),
                               q_d=HOME_Q.copy(), current_errors="", last_motion_errors="")

    has_errors = False

    def move(self, motion: object, asynchronous: bool = False) -> None:
        self.calls.append(type(motion).__name__)

    def stop(self) -> None:
        self.calls.append("stop")

    def join_motion(self, timeout: float = 0.0) -> bool:
        return True


def arm_behind_the_layer() -> tuple[FakeFrankyRobot, _FrankyArm, SafetyLayer]:
    """The arm wired to its safety layer as `FrankaRobot.__init__` wires it."""
    robot = FakeFrankyRobot()
    arm = _FrankyArm(FrankaConfig("127.0.0.1"), robot, None, PandaModel())
    urdf = PandaModel().limits
    layer = SafetyLayer(arm, CommandLimiter(SafetyLimits(urdf.lower, urdf.upper, urdf.velocity), PandaModel(), 15.0))
    arm.may_send = FrankaRobot.estop_guard(layer)
    return robot, arm, layer


def step_waiting_for_its_period(robot: FakeFrankyRobot, arm: _FrankyArm, layer: SafetyLayer) -> threading.Thread:
    """Start a step in a thread and return once it waits inside the arm for the period
    boundary at robot time 1.0 (the clock stands at 0.0)."""
    arm._next_time = 1.0
    thread = threading.Thread(target=layer.step, args=(np.r_[np.zeros(6), 0.4, 0.0],), daemon=True)
    thread.start()
    reads = robot.reads
    deadline = time.monotonic() + 10.0
    while robot.reads < reads + 5:  # it polls the clock every 2 ms while it waits
        assert time.monotonic() < deadline, "the step never reached its wait"
        time.sleep(0.001)
    return thread


def test_a_step_waiting_for_its_period_sends_its_motion() -> None:
    """The control case: with no e-stop the waiting step sends its velocity motion."""
    robot, arm, layer = arm_behind_the_layer()
    thread = step_waiting_for_its_period(robot, arm, layer)
    assert robot.calls == []
    robot.now = 1.0
    thread.join(10)
    assert robot.calls == ["JointVelocityMotion"]


def test_an_estop_during_the_wait_sends_nothing_after_the_halt() -> None:
    robot, arm, layer = arm_behind_the_layer()
    thread = step_waiting_for_its_period(robot, arm, layer)
    layer.estop("operator")
    robot.now = 1.0
    thread.join(10)
    assert not thread.is_alive()
    assert robot.calls == ["stop"]  # the halt, and no motion after it


def test_a_watchdog_halt_does_not_block_the_next_command() -> None:
    """The guard is the e-stop's, not every halt's: after a watchdog stop (a slow
    caller) the next command still goes out."""
    robot, arm, layer = arm_behind_the_layer()
    arm.halt()
    robot.now = 1.0
    layer.step(np.r_[np.zeros(6), 0.4, 0.0])
    assert robot.calls == ["stop", "JointVelocityMotion"]
