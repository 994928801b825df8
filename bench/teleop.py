"""Benchmark: hand teleop end to end, from frame capture to command sent.

The live loop runs in real time at 15 Hz on the simulated Panda (`TeleopLoop.start`,
its own thread, as the studio runs it): each period grabs one capture of every view,
estimates the hand per view, triangulates, filters causally, retargets, solves IK
(and refines with DemoDiffusion assist where asked), and sends the action through
the safety layer. Latency = the time the action is sent minus the capture time of
the frames it follows; fps = control periods completed per second of wall time.

Configurations, measured one after the other in one run:
- `mediapipe_2views` (the headline, the top-level keys): MediaPipe Hands in video
  mode on two 640x480 views of a drawn hand (`bench.mediapipe.drawn_hand`, moving
  2 px a frame) from a parallel stereo pair 15 cm apart above the table. A drawing
  is no real hand, so its triangulated 3D pose is not a reachable target and the
  controller mostly refuses it; every period still sends its (zero) command, and the
  latency covers the whole path;
- `synthetic_2views`, `synthetic_4views`: the simulated capture rig (two or all four
  cameras) watching the synthetic operator through the synthetic estimator, clutch
  held: the robot follows the hand (engaged);
- `synthetic_4views_assist_k0.2` / `_k0.4`: the same with DemoDiffusion assist on
  the bundled policy (one torch thread): what refinement costs per command.
The states the controller was in are counted per configuration.
"""
from __future__ import annotations

import os
import time
from collections import Counter
from typing import Callable

import numpy as np

#: Real-time seconds each configuration runs.
SECONDS = 6.0
WIDTH, HEIGHT = 640, 480
#: The drawn-hand stereo pair: focal length (px), baseline (m), disparity (px), height (m).
F_PX, BASELINE_M, DISPARITY_PX, CAMERA_Z = 600.0, 0.15, 160.0, 1.0


def stereo_rig_above_table():
    """Two cameras 15 cm apart at z = 1 m looking straight down at the workspace."""
    from demodiffusion_core.capture.rig import Camera, CameraRig

    cams = []
    R = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns: camera x, y, z in the world
    for name, y in (("top_left", -BASELINE_M / 2), ("top_right", BASELINE_M / 2)):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, (0.5, y, CAMERA_Z)
        cams.append(Camera(name, WIDTH, HEIGHT, [[F_PX, 0, (WIDTH - 1) / 2], [0, F_PX, (HEIGHT - 1) / 2], [0, 0, 1]],
                           np.zeros(5), T))
    return CameraRig(tuple(cams))


class DrawnHandCameras:
    """Two views of a drawn hand (pre-rendered video, cycled) through MediaPipe."""

    def __init__(self, views, frames: int = 60) -> None:  # noqa: ANN001 - an entered ImageViews
        from bench.mediapipe import drawn_hand

        self.views = views
        shifts = {"top_left": DISPARITY_PX / 2, "top_right": -DISPARITY_PX / 2}
        self.frames = [{name: drawn_hand(scale=0.7, center=(320 + shift + 2 * abs(i % 40 - 20), 300))[0]
                        for name, shift in shifts.items()} for i in range(frames)]
        self.index = 0

    def read(self, now: float):  # noqa: ANN201 - LiveViews
        frames = self.frames[self.index % len(self.frames)]
        self.index += 1
        return self.views.detect(frames, now)  # captured now: the frame is in hand at the period's start


def _run_loop(source_factory: Callable, tracker_factory: Callable, seconds: float, noise_level: float = 0.0,
              policy=None) -> dict:  # noqa: ANN001
    from demodiffusion_core.robot.ik import IKSolver
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task
    from demodiffusion_core.teleop.controller import TeleopConfig, TeleopController
    from demodiffusion_core.teleop.hand import HandTeleop
    from demodiffusion_core.teleop.loop import TeleopLoop

    task = make_task("close_laptop")
    env = TaskEnv(task, task.nominal_layout())
    try:
        controller = TeleopController(TeleopConfig(noise_level=noise_level), IKSolver(), policy, task.prompt)
        source = source_factory()
        hand = HandTeleop(source, tracker_factory(), controller)
        hand.set_clutch(True)
        steps = []
        obs = env.reset()
        controller.warm_up(obs)  # as the studio does before its loop starts
        loop = TeleopLoop(env, controller, obs, before_tick=hand.tick, on_step=steps.append)
        start = time.perf_counter()
        loop.start()
        time.sleep(seconds)
        loop.stop()
        wall = time.perf_counter() - start
    finally:
        env.close()
    if loop.error is not None:
        raise loop.error
    lat = np.array([s.latency_s for s in steps if s.latency_s is not None]) * 1e3
    plan = np.array([s.command.plan_seconds for s in steps]) * 1e3
    return {"p50_ms": float(np.percentile(lat, 50)) if len(lat) else None,
            "p95_ms": float(np.percentile(lat, 95)) if len(lat) else None,
            "fps": len(steps) / wall, "commands": len(steps), "commands_following_a_hand": int(len(lat)),
            "plan_ms_mean": float(plan.mean()) if len(plan) else None,
            "states": dict(Counter(s.command.state for s in steps)), "hand_frames": hand.frames,
            "hand_tracked": hand.tracked}


def run(repeats: int = 1, seconds: float = SECONDS) -> dict:
    """Every configuration once for `seconds` of real time (`repeats` is not used: a
    real-time run is one long sample, not a best-of)."""
    import torch

    from demodiffusion_core.hand.estimators.mediapipe import MediaPipeConfig, MediaPipeEstimator
    from demodiffusion_core.policy.bundled import bundled_checkpoint_path
    from demodiffusion_core.policy.checkpoint import load_policy
    from demodiffusion_core.sim.operator import SimulatedHandCameras, SyntheticOperator
    from demodiffusion_core.teleop.hand import ImageViews, LiveHandTracker

    torch.set_num_threads(1)
    out: dict = {"seconds_each": seconds, "rate_hz": 15.0, "cpu_count": os.cpu_count(),
                 "load_average_1min_before": os.getloadavg()[0], "configs": {}}
    rig2 = stereo_rig_above_table()
    with ImageViews(MediaPipeEstimator(MediaPipeConfig(max_num_hands=1)), rig2.names) as views:
        source = DrawnHandCameras(views)
        source.read(0.0)  # build the graphs before timing
        out["configs"]["mediapipe_2views"] = _run_loop(lambda: source, lambda: LiveHandTracker(rig2), seconds) | {"views": 2}
    operator = SyntheticOperator.for_task("close_laptop", seed=0)
    full = SimulatedHandCameras(operator).rig
    for views in (2, 4):
        rig = full.subset(full.names[:views]) if views < len(full.names) else full

        def cams(rig=rig):  # noqa: ANN001, ANN202
            return SimulatedHandCameras(operator, rig, rng=np.random.default_rng(0))

        out["configs"][f"synthetic_{views}views"] = _run_loop(
            cams, lambda rig=rig: LiveHandTracker(rig, operator.retarget_params()), seconds) | {"views": views}
    policy, _ = load_policy(bundled_checkpoint_path())
    for k in (0.2, 0.4):
        out["configs"][f"synthetic_4views_assist_k{k}"] = _run_loop(
            lambda: SimulatedHandCameras(operator, full, rng=np.random.default_rng(0)),
            lambda: LiveHandTracker(full, operator.retarget_params()), seconds, k, policy) | {"views": 4, "noise_level": k}
    head = out["configs"]["mediapipe_2views"]
    out.update({"p50_ms": head["p50_ms"], "p95_ms": head["p95_ms"], "fps": head["fps"], "views": head["views"]})
    out["load_average_1min_after"] = os.getloadavg()[0]
    return out


def describe(r: dict) -> str:
    lines = [f"Hand teleop, frame capture -> command sent, {r['seconds_each']:.0f} s real time each at "
             f"{r['rate_hz']:.0f} Hz, {r['cpu_count']} CPUs, load average {r['load_average_1min_before']:.1f} -> "
             f"{r['load_average_1min_after']:.1f}"]
    for name, c in r["configs"].items():
        lat = "n/a" if c["p50_ms"] is None else f"p50 {c['p50_ms']:5.1f} ms, p95 {c['p95_ms']:5.1f} ms"
        lines.append(f"  {name:30s} {lat}, {c['fps']:4.1f} fps, plan {c['plan_ms_mean']:5.1f} ms/tick, "
                     f"hand {c['hand_tracked']}/{c['hand_frames']}, states {c['states']}")
    return "\n".join(lines)
