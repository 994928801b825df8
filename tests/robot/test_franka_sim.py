"""The Franka backend against franky-sim (the libfranka protocol; MuJoCo behind it).

franky-sim checks no limits and raises no reflexes, so what these tests show is the
protocol path and what our safety layer let through: every figure is read back from
the simulated robot. Times are the robot's own clock (franky-sim's simulated time,
which runs slower than real time on a loaded machine); the control loop paces itself
on that clock, as it does on hardware. The tests share one connection and run in file
order (each starts where the previous one left the arm), about 12 s of robot time in
all; on a loaded 2-core machine franky-sim runs at 0.1-0.2x real time, so they are
marked slow.
"""
from __future__ import annotations

import threading

import numpy as np
import pytest

from demodiffusion_core.robot.model import HOME_Q

franka = pytest.importorskip("demodiffusion_core.robot.franka")
pytest.importorskip("franky", reason="franky-control is not installed (the 'franky' extra)")

from demodiffusion_core.robot.franka import FrankaConfig, FrankaRobot  # noqa: E402
from demodiffusion_core.robot.safety import EmergencyStopError  # noqa: E402

pytestmark = pytest.mark.slow

PERIOD = 1.0 / 15.0
#: How close the slow move to the start gets (measured on franky-sim: 0.1-1.6 mrad
#: after the arm settles; its joint servo lags the motion generator).
START_TOLERANCE = 0.005


@pytest.fixture(scope="module")
def robot(franky_sim: str) -> FrankaRobot:
    r = FrankaRobot(FrankaConfig(franky_sim, start_speed=0.5, gripper_speed=0.1))
    r.recover()
    yield r
    r.close()


def at_start(robot: FrankaRobot, q: np.ndarray = HOME_Q, tolerance: float = 0.05):
    """Move to q (confirmed) unless the arm is already within `tolerance` rad of it."""
    if np.abs(robot.observe().robot.q - q).max() > tolerance:
        robot.confirm_start(q)
        return robot.reset(q)
    return robot.observe()


def test_robot_check_command(franky_sim, capsys) -> None:
    import json

    from app.cli import main

    assert main(["robot", "check", "--robot-ip", franky_sim, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model"] == "fr3" and out["connection"]["connected"] and len(out["q"]) == 7
    assert out["limits"]["lower"][5] == pytest.approx(0.4398) and out["runs"]["methods"] == ["kinematic"]
    assert "object_state" in out["runs"]["why"]


def test_connect_reads_the_model_and_limits_from_the_robot(robot) -> None:
    info = robot.describe()
    assert info["model"] == "fr3" and info["connection"]["connected"]
    limits = info["limits"]
    assert limits["upper"][3] == pytest.approx(-0.1169) and limits["lower"][5] == pytest.approx(0.4398)  # FR3, not Panda
    assert limits["acceleration"] == [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
    assert len(info["q"]) == 7
    # the FR3 model's TCP is the Panda model's panda_hand_tcp (same kinematics, other limits)
    from demodiffusion_core.robot.model import PandaModel

    assert np.abs(robot.model.fk(HOME_Q) - PandaModel().fk(HOME_Q)).max() < 1e-5


def test_reset_needs_a_confirmation_and_reaches_the_start(robot) -> None:
    with pytest.raises(ValueError, match="not confirmed"):
        robot.reset(HOME_Q)
    robot.confirm_start(HOME_Q)
    obs = robot.reset(HOME_Q)
    assert np.abs(obs.robot.q - HOME_Q).max() < START_TOLERANCE
    with pytest.raises(ValueError, match="not confirmed"):  # one confirmation, one move
        robot.reset(HOME_Q)
    q = HOME_Q.copy()
    q[5] = 0.2  # inside the Panda's range, outside the FR3's [0.4398, 4.6216]
    with pytest.raises(ValueError, match="joint6"):
        robot.confirm_start(q)


def test_velocity_commands_are_tracked_and_stop_by_themselves(robot) -> None:
    """The watchdog: 15 commands of 0.3 rad/s on joint 1, then none. The arm moves
    0.3 rad/s x 1 s; with no next command it stops within the motion's two periods
    plus the ramp down."""
    at_start(robot)
    q0 = robot.observe().robot.q
    for _ in range(15):
        obs = robot.step(np.r_[0.3, np.zeros(6), 0.0])
    t_last = obs.robot.time
    speeds, times = [], []
    while robot.observe().robot.time < t_last + 0.5:
        o = robot.observe().robot
        speeds.append(abs(o.dq[0]))
        times.append(o.time - t_last)
    moved = robot.observe().robot.q - q0
    stopped_at = times[int(np.flatnonzero(np.array(speeds) > 0.01).max(initial=0))]
    print(f"watchdog: moved {moved[0]:.4f} rad (commanded {0.3 * 15 * PERIOD:.4f}); at rest {stopped_at * 1e3:.0f} ms "
          "(robot time) after the last command")
    assert moved[0] == pytest.approx(0.3 * 15 * PERIOD, abs=0.06)  # 0.3 rad/s for 15 periods (ramp + lag)
    assert np.abs(moved[1:]).max() < 0.01
    assert stopped_at < 2 * PERIOD + 0.1  # stopped by itself within the motion + ramp down (robot time)
    assert speeds[-1] < 0.01


def test_estop_stops_a_command_stream_within_a_control_period(robot) -> None:
    at_start(robot)
    done = threading.Event()
    errors: list[BaseException] = []

    def stream() -> None:
        try:
            for _ in range(200):
                robot.step(np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.4, 0.0])
        except EmergencyStopError as exc:
            errors.append(exc)
        finally:
            done.set()

    thread = threading.Thread(target=stream)
    thread.start()
    try:
        start = robot.observe().robot.time
        while robot.observe().robot.time < start + 0.3:  # moving at 0.4 rad/s
            pass
        assert abs(robot.observe().robot.dq[6]) > 0.3
        t_stop = robot.observe().robot.time
        robot.safety.estop("test")
        speeds, times = [], []
        while robot.observe().robot.time < t_stop + 0.3:
            o = robot.observe().robot
            speeds.append(abs(o.dq[6]))
            times.append(o.time - t_stop)
        done.wait(30)
        thread.join(30)
        assert errors, "the stream went on after the e-stop"
        moving = np.flatnonzero(np.array(speeds) > 0.01)
        print(f"e-stop: at rest {times[int(moving.max(initial=0))] * 1e3:.0f} ms (robot time) after estop()")
        assert times[int(moving.max(initial=0))] <= PERIOD  # at rest within one control period (robot time)
        with pytest.raises(EmergencyStopError):
            robot.step(np.r_[np.zeros(7), 0.0])
    finally:  # the later tests share this arm: never leave it e-stopped
        robot.safety.estop("test cleanup")
        done.wait(30)
        robot.safety.release_estop()


def test_gripper_follows_the_closing_command(robot) -> None:
    at_start(robot)
    for _ in range(20):
        obs = robot.step(np.r_[np.zeros(7), 1.0])
    t = obs.robot.time
    while robot.observe().robot.time < t + 1.5 and robot.observe().robot.gripper_opening > 0.05:
        pass
    assert robot.observe().robot.gripper_opening < 0.05  # grasped (franky-sim grasps nothing as a success)
    for _ in range(20):
        obs = robot.step(np.r_[np.zeros(7), 0.0])
    t = obs.robot.time
    while robot.observe().robot.time < t + 1.5 and robot.observe().robot.gripper_opening < 0.95:
        pass
    assert robot.observe().robot.gripper_opening > 0.95


def test_kinematic_rollout_of_the_real_closelaptop_demo(robot, real_demo_path) -> None:
    """The executor drives the simulated FR3 along the first 3 s of the real demo,
    retargeted with the connected robot's own model and limits. The robot's joints at
    each re-plan are compared with the demo's IK joints for that frame."""
    from demodiffusion_core.demo import retarget_to_robot
    from demodiffusion_core.hand.io import load_release_npy
    from demodiffusion_core.rollout import ExecutorConfig, execute
    from demodiffusion_core.types import HandTrajectory

    hand, _ = load_release_npy(real_demo_path)
    n = 45
    hand = HandTrajectory(hand.keypoints[:n], hand.valid[:n], hand.timestamps[:n], hand.rate_hz, hand.handedness,
                          hand.confidence[:n])
    solver = robot.ik_solver()
    demo = retarget_to_robot(hand, solver=solver)
    robot.begin_session(prompt="close the laptop", confirmed_start=demo.ik.joints.q[0])
    episode = execute(robot, demo, ExecutorConfig(method="kinematic"), solver=solver)
    q_demo = demo.ik.joints.q
    errors = np.array([np.abs(r.observation.robot.q - q_demo[r.frame]).max() for r in episode.replans])
    final = np.abs(robot.observe().robot.q - q_demo[-1]).max()
    print(f"joint error at re-plans: median {np.median(errors):.4f} max {errors.max():.4f} rad; final {final:.4f} rad")
    assert episode.steps == n - 1
    assert errors.max() < 0.05 and final < 0.05


def test_hostile_commands_through_the_robot(robot) -> None:
    """50 rad/s on every joint, NaN, and joint 7 driven past its limit: what reached the
    robot (the layer's report) and what the robot did (its measured state)."""
    at_start(robot)
    with pytest.raises(ValueError, match="non-finite"):
        robot.step(np.r_[np.nan, np.zeros(7)])
    limits = robot.limits
    peak = np.zeros(7)
    q7 = []
    for _ in range(20):  # 1.3 s toward joint 7's upper limit (2.2 rad away) at "50 rad/s"
        obs = robot.step(np.r_[np.zeros(6), 50.0, 0.0])
        sent = robot.safety.last_report.sent
        assert abs(sent[6]) <= limits.velocity[6] + 1e-9
        peak = np.maximum(peak, np.abs(obs.robot.dq))
        q7.append(obs.robot.q[6])
    assert peak[6] <= limits.velocity[6] * 1.05
    assert max(q7) <= limits.upper[6] - limits.joint_margin + 0.01
    assert max(q7) > limits.upper[6] - 0.3  # it did get driven to the limit

