"""What keeps the teleop loop at its rate when a stage is slow: the background worker,
the pipelined hand (a capture estimated beside the loop is followed when it is ready)
and the assist refining per chunk (a late refinement sends the policy's plan for the
tick from the newest refined chunk). Slow stages are gated by events, not timed."""
from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

from demodiffusion_core.robot.model import HOME_Q, PandaModel
from demodiffusion_core.teleop.controller import (
    OperatorInput,
    TeleopConfig,
    TeleopController,
)
from demodiffusion_core.teleop.hand import (
    HandTeleop,
    LiveHandTracker,
    LiveViews,
    TrackedHand,
)
from demodiffusion_core.teleop.worker import BackgroundJob


def test_background_job_runs_one_job_at_a_time_and_raises_its_error_in_the_caller():
    job = BackgroundJob("test-worker")
    gate, ran = threading.Event(), []
    assert job.submit(lambda: (gate.wait(10), ran.append(1)))
    assert not job.submit(lambda: ran.append(2))  # busy: skipped, not queued
    assert not job.wait(0.01) and job.busy
    gate.set()
    assert job.wait(10) and ran == [1]

    def fail() -> None:
        raise RuntimeError("estimator broke")

    assert job.submit(fail)
    with pytest.raises(RuntimeError, match="estimator broke"):
        job.wait(10)
    assert job.submit(lambda: ran.append(3)) and job.wait(10) and ran == [1, 3]  # raised once, then usable
    job.close()
    with pytest.raises(RuntimeError, match="closed"):
        job.submit(lambda: None)


class GatedViews:
    """A hand source whose reads block until the test lets them through; it sees the
    synthetic operator at the robot's ready pose (all views)."""

    def __init__(self) -> None:
        from demodiffusion_core.sim.operator import (
            SimulatedHandCameras,
            SyntheticOperator,
        )

        self.operator = SyntheticOperator.for_task("close_laptop", seed=0)
        self.cams = SimulatedHandCameras(self.operator, rng=np.random.default_rng(0), start_on_first_read=False)
        self.gate = threading.Event()
        self.reading = threading.Event()
        self.reads: list[float] = []

    def read(self, now: float) -> LiveViews:
        self.reads.append(now)
        self.reading.set()
        assert self.gate.wait(10)
        return self.cams.read(now)


def test_a_pipelined_tick_does_not_wait_past_its_budget_and_the_capture_is_followed_when_ready():
    source = GatedViews()
    controller = TeleopController(TeleopConfig())
    seen: list[TrackedHand] = []
    hand = HandTeleop(source, LiveHandTracker(source.cams.rig, source.operator.retarget_params()), controller,
                      budget_s=0.0, clock=lambda: 100.0, on_tracked=seen.append)
    hand.set_clutch(True)
    try:
        hand.tick(1.0)  # the capture at 1.0 is in work: the tick returns with nothing pushed
        assert source.reading.wait(10)
        assert source.reads == [1.0] and hand.frames == 0
        hand.tick(2.0)  # still in work: no second capture is started (no queue builds up)
        assert source.reads == [1.0]
        source.gate.set()
        assert hand._job.wait(10)
        assert hand.frames == 1 and seen[0].time == 1.0  # stamped with its capture time
        assert seen[0].tcp_pose is not None and controller._latest.time == 1.0
        assert set(seen[0].stages) >= {"wait", "read", "triangulate", "filter", "retarget", "capture_to_input"}
        assert seen[0].stages["capture_to_input"] == pytest.approx(99.0)  # the test's clock: 100 - 1
        hand.tick(3.0)  # idle again: the next tick starts the next capture
        assert hand._job.wait(10) and source.reads == [1.0, 3.0] and hand.frames == 2
    finally:
        source.gate.set()
        hand.close()


class GatedPolicy:
    """A stand-in policy: `sample` waits for the test's gate and returns the chunk it
    was given plus a known offset per call (the refinement is then exactly known)."""

    def __init__(self, horizon: int = 10) -> None:
        self.config = SimpleNamespace(horizon=horizon, action_dim=8, n_obs_steps=2)
        self.gate = threading.Event()
        self.gate.set()
        self.calls = 0

    def sample(self, obs, prompt, init_actions=None, noise_level=1.0, generator=None):
        assert self.gate.wait(10)
        self.calls += 1
        out = np.array(init_actions, dtype=np.float64)
        out[..., :7] += 0.001 * self.calls  # tiny: stays within the velocity clip
        return out


def test_a_late_refinement_sends_the_newest_chunks_plan_for_this_tick(env):
    policy = GatedPolicy()
    controller = TeleopController(TeleopConfig(noise_level=0.2), policy=policy, prompt="close the laptop")
    obs = env.reset(HOME_Q)
    target = PandaModel().fk(HOME_Q[None])[0]
    target[:3, 3] += [0.0, 0.0, 0.04]  # 4 cm up: within the start check, a few ticks of motion
    t = 0.0
    try:
        while True:  # ramp (no refinement) until engaged
            controller.push(OperatorInput(target, 0.0, t))
            cmd = controller.tick(obs, t)
            obs = env.step(cmd.action)
            t += 1 / 15
            if cmd.state == "engaged" and cmd.assist_chunk is not None:
                break
        # without a deadline the tick waited for its own chunk: its first action, refined
        first = cmd.assist_chunk
        assert cmd.assist_offset == 0 and first.tick == controller._ticks and policy.calls >= 1
        np.testing.assert_allclose(cmd.action[:7], first.refined[0, :7])
        np.testing.assert_allclose(first.refined[:, :7] - first.retargeted[:, :7], 0.001 * policy.calls)
        policy.gate.clear()  # the next refinement is slow
        later = OperatorInput(target, 0.0, t)
        controller.push(later)
        cmd = controller.tick(obs, t, deadline=t)  # the deadline has come: no wait
        assert cmd.assist_chunk is first and cmd.assist_offset == 1 and cmd.state == "engaged"
        np.testing.assert_allclose(cmd.action[:7], first.refined[1, :7])  # the plan for this tick
        np.testing.assert_allclose(cmd.refined, first.refined[1:])  # the plan in effect, from this tick on
        assert cmd.input_time == first.input_time  # it follows the older input: the latency says so
        obs = env.step(cmd.action)
        policy.gate.set()
        t += 1 / 15
        controller.push(OperatorInput(target, 0.0, t))
        cmd = controller.tick(obs, t)  # the slow chunk is done; this tick's is refined and sent
        assert cmd.assist_offset == 0 and cmd.input_time == t
        # releasing the clutch ends the engagement: its chunks are never sent again
        controller.release()
        controller.tick(obs, t + 1 / 15)
        assert controller._planner.usable(controller._ticks) is None
    finally:
        policy.gate.set()
        controller.close()


class DrawnCamera:
    """A live camera (`capture.live.FrameSource`) showing the bench's drawn hand at 30 fps."""

    def __init__(self, name: str, frames: list[np.ndarray]) -> None:
        self.name, self.width, self.height = name, 640, 480
        self.frames, self.index, self.closed = frames, 0, threading.Event()

    def read(self):
        import time

        if self.closed.wait(1 / 30):
            return None
        self.index += 1
        return self.frames[self.index % len(self.frames)], time.time_ns()

    def close(self) -> None:
        self.closed.set()


def test_live_cameras_through_mediapipe_pipelined_give_the_drawn_hand_with_capture_times():
    """With a rig: grabber threads, MediaPipe per view (`LIVE_MEDIAPIPE`, parallel views),
    the pipelined tick. The tracked keypoints lie on the drawn hand (its 3D truth from the
    stereo geometry), stamped with the frames' capture times on the loop's clock."""
    import time

    from bench.teleop import DrawnHandCameras, stereo_rig_above_table
    from demodiffusion_core.hand.estimators.mediapipe import MediaPipeEstimator
    from demodiffusion_core.teleop.hand import (
        LIVE_MEDIAPIPE,
        CameraHandSource,
        ImageViews,
    )

    rig = stereo_rig_above_table()
    seen: list[TrackedHand] = []
    with ImageViews(MediaPipeEstimator(LIVE_MEDIAPIPE), rig.names) as views:
        drawn = DrawnHandCameras(views, frames=1)  # one still frame per view: its truth is known
        truth = drawn.truth_3d(rig)[0]
        source = CameraHandSource([DrawnCamera(n, [drawn.frames[0][n]]) for n in rig.names], views, time.monotonic)
        hand = HandTeleop(source, LiveHandTracker(rig), TeleopController(TeleopConfig()), budget_s=0.05,
                          on_tracked=seen.append)
        try:
            while len(seen) < 5:
                now = time.monotonic()
                hand.tick(now)
                assert hand._job.wait(30)
                assert not seen or seen[-1].time <= time.monotonic()
                time.sleep(1 / 15)
        finally:
            hand.close()
            source.close()
    last = seen[-1]
    assert last.stages["estimate"] > 0 and last.stages["estimate_sum"] >= last.stages["estimate"]
    assert last.stages["capture_to_input"] >= last.stages["read"]  # the capture time precedes the read
    err = np.linalg.norm(last.keypoints - truth, axis=1)
    assert np.isfinite(err).sum() >= 18 and np.nanmedian(err) < 0.01  # measured: 4 mm (bench teleop accuracy)
