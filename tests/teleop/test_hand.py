"""Hand teleop in simulation: the simulated capture rig watches a synthetic operator
(the synthetic estimator: 1 px noise, 15 % outliers, 10 % dropouts per view), the live
path triangulates, filters causally, retargets and drives the Panda. The TCP (pinocchio
FK of the measured joints) must track the operator's retargeted wrist, computed
independently from the operator's true keypoints."""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.robot.model import PandaModel
from demodiffusion_core.teleop.controller import TeleopConfig, TeleopController
from demodiffusion_core.teleop.hand import HandTeleop, LiveHandTracker, LiveViews, retarget_frame
from demodiffusion_core.teleop.loop import TeleopLoop

PERIOD = 1 / 15


class FakeClock:
    now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture(scope="module")
def operator():
    from demodiffusion_core.sim.operator import SyntheticOperator

    return SyntheticOperator.for_task("close_laptop", seed=0)


def _session(operator, clutch: bool = True):
    from demodiffusion_core.sim.operator import SimulatedHandCameras
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task

    task = make_task("close_laptop")
    env = TaskEnv(task, task.nominal_layout())
    cams = SimulatedHandCameras(operator, rng=np.random.default_rng(1))
    controller = TeleopController(TeleopConfig())
    hand = HandTeleop(cams, LiveHandTracker(cams.rig, operator.retarget_params()), controller)
    hand.set_clutch(clutch)
    clock = FakeClock()
    return env, cams, hand, TeleopLoop(env, controller, env.reset(), before_tick=hand.tick, clock=clock), clock


def test_tcp_tracks_the_operators_retargeted_wrist(operator):
    env, cams, hand, loop, clock = _session(operator)
    model = PandaModel()
    params = operator.retarget_params()
    errors, states = [], []
    try:
        for _ in range(int(operator.duration_s * 15) + 15):
            step = loop.step_once()
            clock.now += PERIOD
            truth, _ = retarget_frame(operator.keypoints_at(cams.elapsed(step.sent_time)), np.ones(21, bool), params)
            tcp = model.fk(step.after.robot.q[None])[0]
            errors.append(np.linalg.norm(tcp[:3, 3] - truth[:3, 3]))
            states.append(step.command.state)
        success = env.success()
    finally:
        env.close()
    errors = np.asarray(errors)
    # Measured (seed 0 operator, seed 1 estimator): median 5 mm, p95 12 mm, max 25 mm,
    # one control period after the capture; the tolerances leave room for the noise.
    assert set(states) == {"engaged"}
    assert np.median(errors) < 0.010
    assert np.percentile(errors, 95) < 0.025
    assert errors.max() < 0.04
    # a target needs the wrist measured in that capture: 201 of 222 captures had it
    assert hand.tracked >= 0.85 * hand.frames
    assert success  # the operator closed the laptop through the robot


def test_without_the_clutch_the_hand_moves_nothing(operator):
    env, _, hand, loop, clock = _session(operator, clutch=False)
    q0 = loop.obs.robot.q.copy()
    try:
        for _ in range(60):
            step = loop.step_once()
            clock.now += PERIOD
            assert step.command.state == "idle" and not step.command.action[:7].any()
    finally:
        env.close()
    assert hand.tracked >= 0.85 * 60  # the hand was seen: only the clutch holds the robot
    assert np.abs(loop.obs.robot.q - q0).max() < 2e-3


def test_a_lost_hand_brings_the_dead_man_stop(operator):
    env, cams, hand, loop, clock = _session(operator)
    try:
        for _ in range(45):  # 3 s of tracking: the hand moves toward the laptop
            loop.step_once()
            clock.now += PERIOD
        lost_at = clock.now
        cams.read = lambda now: LiveViews(cams.rig.names, np.full((4, 21, 2), np.nan), np.zeros((4, 21)), now)
        states = []
        for _ in range(15):
            step = loop.step_once()
            clock.now += PERIOD
            states.append((step.sent_time - lost_at, step.command.state, step.command.action[:7].any()))
    finally:
        env.close()
    for age, state, moving in states:
        if age > 0.5 + PERIOD:  # the last tracked frame was one period before the loss
            assert state == "deadman" and not moving
    assert states[-1][1] == "deadman"
