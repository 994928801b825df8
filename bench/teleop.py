"""Benchmark: hand teleop end to end, from frame capture to command sent.

The live loop runs in real time at 15 Hz on the simulated Panda (`TeleopLoop.start`,
its own thread, as the studio runs it): each period grabs one capture of every view,
estimates the hand per view, triangulates, filters causally, retargets, solves IK
(and refines with DemoDiffusion assist where asked), and sends the action through
the safety layer. Latency = the time the action is sent minus the capture time of
the frames it follows; fps = control periods completed per second of wall time.

Each period's path is timed stage by stage (`stages_ms`, medians over the commands
that followed a new hand input): `wait` (capture to the start of its read), `read`
(capture and per-view estimation, views in parallel threads), `estimate` (the slowest
view's MediaPipe), `estimate_sum` (all views' MediaPipe: what a sequential read would
take), `triangulate`, `filter` (the causal filter), `retarget`,
`capture_to_input` (capture to the target handed to the controller),
`input_to_command` (from there to the command sent: waiting for the tick, the IK,
the assist), `plan` (the controller's tick: IK + chunk + waiting for the assist),
`assist_wait`, `refine` (one refinement, in the assist's worker, per chunk) and
`send` (`env.step`, after the command is sent: not in the latency).

Configurations, measured one after the other in one run, each against the path it
replaced in the same conditions:
- `mediapipe_2views` (the headline, the top-level keys): MediaPipe Hands in video
  mode on two 640x480 views of a drawn hand (`bench.mediapipe.drawn_hand`, moving
  2 px a frame) from a parallel stereo pair 15 cm apart above the table, as the
  studio runs it: `LIVE_MEDIAPIPE` (one hand, the lite landmark model), views in
  parallel threads, estimation pipelined beside the loop (`HandTeleop(budget_s=...)`).
  A drawing is no real hand, so its triangulated 3D pose is not a reachable target and
  the controller refuses it; every period still sends its (zero) command, and the
  latency covers the whole path;
- `mediapipe_2views_sequential`: the same with the two views estimated one after the other;
- `mediapipe_2views_full`: the same (parallel) with the full landmark model (model_complexity 1);
- `mediapipe_2views_previous`: the path before: full model, estimation inside the tick;
- `synthetic_2views`, `synthetic_4views`: the simulated capture rig (two or all four
  cameras) watching the synthetic operator through the synthetic estimator, clutch
  held: the robot follows the hand (engaged);
- `synthetic_4views_assist_k0.2` / `_k0.4`: the same with DemoDiffusion assist on
  the bundled policy (one torch thread), refined per chunk in the assist's worker;
  `..._per_tick`: the previous assist, one refinement inside every tick (the loop
  gives the controller no deadline). k = 0.4 is 8 denoising steps, k = 0.2 four.
The states the controller was in are counted per configuration. `accuracy` compares
the two landmark models on the drawn hand's own keypoints (where they were drawn):
the 2D error per view (px) and the 3D error of the triangulated keypoints (mm), video
mode over the same 60 frames.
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
#: Stages reported, in path order.
STAGES = ("wait", "read", "estimate", "estimate_sum", "triangulate", "filter", "retarget", "capture_to_input", "input_to_command",
          "plan", "assist_wait", "refine", "send")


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
    """Two views of a drawn hand (pre-rendered video, cycled) through MediaPipe.

    `truth_2d[i]` (C, 21, 2): where frame i's keypoints were drawn in each view;
    `truth_3d(rig)[i]` (21, 3): those keypoints in the world, on the drawing's plane."""

    def __init__(self, views, frames: int = 60) -> None:  # noqa: ANN001 - an entered ImageViews
        from bench.mediapipe import drawn_hand

        self.views = views
        shifts = {"top_left": DISPARITY_PX / 2, "top_right": -DISPARITY_PX / 2}
        drawn = [{name: drawn_hand(scale=0.7, center=(320 + shift + 2 * abs(i % 40 - 20), 300))
                  for name, shift in shifts.items()} for i in range(frames)]
        self.frames = [{name: d[0] for name, d in f.items()} for f in drawn]
        self.truth_2d = np.array([[f[name][1] for name in shifts] for f in drawn])
        self.index = 0

    def truth_3d(self, rig) -> np.ndarray:  # noqa: ANN001 - the stereo CameraRig
        """(F, 21, 3) world keypoints: the first view's drawn pixels at the depth the
        disparity gives (depth = f * baseline / disparity)."""
        cam = rig.cameras[0]
        depth = F_PX * BASELINE_M / DISPARITY_PX
        first = self.truth_2d[:, 0]  # (F, 21, 2)
        uv1 = np.concatenate([first, np.ones(first.shape[:-1] + (1,))], axis=-1)
        rays = uv1 @ np.linalg.inv(cam.K).T
        return (rays * depth) @ cam.T_world_cam[:3, :3].T + cam.T_world_cam[:3, 3]

    def read(self, now: float):  # noqa: ANN201 - LiveViews
        frames = self.frames[self.index % len(self.frames)]
        self.index += 1
        return self.views.detect(frames, now)  # captured now: the frame is in hand at the period's start


def _ms(values: list[float]) -> float | None:
    return float(np.median(values) * 1e3) if values else None


def _run_loop(source_factory: Callable, tracker_factory: Callable, seconds: float, noise_level: float = 0.0,
              policy=None, *, pipelined: bool = True, assist_deadline: bool = True) -> dict:  # noqa: ANN001
    from demodiffusion_core.robot.ik import IKSolver
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task
    from demodiffusion_core.teleop.controller import TeleopConfig, TeleopController
    from demodiffusion_core.teleop.hand import PIPELINE_BUDGET_FRACTION, HandTeleop
    from demodiffusion_core.teleop.loop import DEADLINE_FRACTION, TeleopLoop

    task = make_task("close_laptop")
    env = TaskEnv(task, task.nominal_layout())
    config = TeleopConfig(noise_level=noise_level)
    tracked: dict[float, dict] = {}
    try:
        controller = TeleopController(config, IKSolver(), policy, task.prompt)
        source = source_factory()
        hand = HandTeleop(source, tracker_factory(), controller,
                          budget_s=PIPELINE_BUDGET_FRACTION / config.rate_hz if pipelined else None,
                          on_tracked=lambda t: tracked.__setitem__(t.time, dict(t.stages)))
        hand.set_clutch(True)
        steps = []
        obs = env.reset()
        controller.warm_up(obs)  # as the studio does before its loop starts
        loop = TeleopLoop(env, controller, obs, before_tick=hand.tick, on_step=steps.append,
                          deadline_fraction=DEADLINE_FRACTION if assist_deadline else None)
        start = time.perf_counter()
        loop.start()
        time.sleep(seconds)
        loop.stop()
        wall = time.perf_counter() - start
        hand.close()
        controller.close()
    finally:
        env.close()
    if loop.error is not None:
        raise loop.error
    followed = [s for s in steps if s.latency_s is not None]
    lat = np.array([s.latency_s for s in followed]) * 1e3
    plan = np.array([s.command.plan_seconds for s in steps]) * 1e3
    stages: dict[str, list[float]] = {k: [] for k in STAGES}
    for s in followed:
        hand_stages = tracked.get(s.command.input_time, {})
        for k, v in hand_stages.items():
            stages[k].append(v)
        if "capture_to_input" in hand_stages:
            stages["input_to_command"].append(s.latency_s - hand_stages["capture_to_input"])
    for s in steps:
        stages["plan"].append(s.command.plan_seconds)
        stages["send"].append(s.step_seconds)
        if noise_level > 0:
            stages["assist_wait"].append(s.command.assist_wait_seconds)
    chunks = {id(s.command.assist_chunk): s.command.assist_chunk for s in steps if s.command.assist_chunk is not None}
    stages["refine"] = [c.seconds for c in chunks.values()]
    offsets = [s.command.assist_offset for s in steps if s.command.assist_offset is not None]
    return {"p50_ms": float(np.percentile(lat, 50)) if len(lat) else None,
            "p95_ms": float(np.percentile(lat, 95)) if len(lat) else None,
            "fps": len(steps) / wall, "commands": len(steps), "commands_following_a_hand": int(len(lat)),
            "plan_ms_mean": float(plan.mean()) if len(plan) else None,
            "stages_ms": {k: _ms(v) for k, v in stages.items() if v},
            "states": dict(Counter(s.command.state for s in steps)), "hand_frames": hand.frames,
            "hand_tracked": hand.tracked, "pipelined": pipelined,
            **({"assist_chunks": len(chunks), "assist_offset_mean": float(np.mean(offsets)) if offsets else None,
                "assist_per_tick": not assist_deadline} if noise_level > 0 else {})}


def _accuracy(configs: dict, frames: int = 60) -> dict:
    """Keypoint error of each MediaPipe config on the drawn hand (video mode, both views)."""
    from demodiffusion_core.capture.keypoints2d import Keypoints2D
    from demodiffusion_core.capture.triangulation import triangulate
    from demodiffusion_core.hand.estimators.mediapipe import MediaPipeEstimator
    from demodiffusion_core.teleop.hand import ImageViews

    rig = stereo_rig_above_table()
    out = {}
    for name, config in configs.items():
        with ImageViews(MediaPipeEstimator(config), rig.names) as views:
            cams = DrawnHandCameras(views, frames)
            got = [cams.read(float(i)) for i in range(frames)]
        pts = np.stack([v.points for v in got])  # (F, C, 21, 2)
        err2d = np.linalg.norm(pts - cams.truth_2d, axis=-1)
        kp = Keypoints2D(rig.names, np.moveaxis(pts, 0, 1), np.moveaxis(np.stack([v.confidence for v in got]), 0, 1))
        tri = triangulate(rig, kp)
        err3d = np.linalg.norm(tri.points - cams.truth_3d(rig), axis=-1)
        seen2d, seen3d = np.isfinite(err2d), np.isfinite(err3d)
        out[name] = {"model_complexity": config.model_complexity, "detected": float(seen2d.all(-1).any(-1).mean()),
                     "px_median": float(np.median(err2d[seen2d])) if seen2d.any() else None,
                     "px_p95": float(np.percentile(err2d[seen2d], 95)) if seen2d.any() else None,
                     "mm_median": float(np.median(err3d[seen3d]) * 1e3) if seen3d.any() else None,
                     "mm_p95": float(np.percentile(err3d[seen3d], 95) * 1e3) if seen3d.any() else None,
                     "triangulated": float(seen3d.mean())}
    return out


def run(repeats: int = 1, seconds: float = SECONDS) -> dict:
    """Every configuration once for `seconds` of real time (`repeats` is not used: a
    real-time run is one long sample, not a best-of)."""
    import dataclasses

    import torch

    from demodiffusion_core.hand.estimators.mediapipe import MediaPipeEstimator
    from demodiffusion_core.policy.bundled import bundled_checkpoint_path
    from demodiffusion_core.policy.checkpoint import load_policy
    from demodiffusion_core.sim.operator import SimulatedHandCameras, SyntheticOperator
    from demodiffusion_core.teleop.hand import LIVE_MEDIAPIPE, ImageViews, LiveHandTracker

    torch.set_num_threads(1)
    out: dict = {"seconds_each": seconds, "rate_hz": 15.0, "cpu_count": os.cpu_count(),
                 "load_average_1min_before": os.getloadavg()[0], "configs": {}}
    rig2 = stereo_rig_above_table()
    full = dataclasses.replace(LIVE_MEDIAPIPE, model_complexity=1)
    for name, config, pipelined, parallel in (("mediapipe_2views", LIVE_MEDIAPIPE, True, True),
                                              ("mediapipe_2views_sequential", LIVE_MEDIAPIPE, True, False),
                                              ("mediapipe_2views_full", full, True, True),
                                              ("mediapipe_2views_previous", full, False, True)):
        with ImageViews(MediaPipeEstimator(config), rig2.names, parallel=parallel) as views:
            source = DrawnHandCameras(views)
            source.read(0.0)  # build the graphs before timing
            out["configs"][name] = _run_loop(lambda: source, lambda: LiveHandTracker(rig2), seconds,
                                             pipelined=pipelined) | {"views": 2, "model_complexity": config.model_complexity,
                                                                        "parallel_views": parallel}
    operator = SyntheticOperator.for_task("close_laptop", seed=0)
    rig4 = SimulatedHandCameras(operator).rig
    for views in (2, 4):
        rig = rig4.subset(rig4.names[:views]) if views < len(rig4.names) else rig4

        def cams(rig=rig):  # noqa: ANN001, ANN202
            return SimulatedHandCameras(operator, rig, rng=np.random.default_rng(0))

        out["configs"][f"synthetic_{views}views"] = _run_loop(
            cams, lambda rig=rig: LiveHandTracker(rig, operator.retarget_params()), seconds) | {"views": views}
    policy, _ = load_policy(bundled_checkpoint_path())
    for k, per_tick in ((0.2, True), (0.2, False), (0.4, True), (0.4, False)):
        name = f"synthetic_4views_assist_k{k}" + ("_per_tick" if per_tick else "")
        out["configs"][name] = _run_loop(
            lambda: SimulatedHandCameras(operator, rig4, rng=np.random.default_rng(0)),
            lambda: LiveHandTracker(rig4, operator.retarget_params()), seconds, k, policy,
            assist_deadline=not per_tick) | {"views": 4, "noise_level": k}
    out["accuracy"] = _accuracy({"lite": LIVE_MEDIAPIPE, "full": full})
    head = out["configs"]["mediapipe_2views"]
    out.update({"p50_ms": head["p50_ms"], "p95_ms": head["p95_ms"], "fps": head["fps"], "views": head["views"],
                "stages_ms": head["stages_ms"]})
    out["load_average_1min_after"] = os.getloadavg()[0]
    return out


def describe(r: dict) -> str:
    lines = [f"Hand teleop, frame capture -> command sent, {r['seconds_each']:.0f} s real time each at "
             f"{r['rate_hz']:.0f} Hz, {r['cpu_count']} CPUs, load average {r['load_average_1min_before']:.1f} -> "
             f"{r['load_average_1min_after']:.1f}"]
    for name, c in r["configs"].items():
        lat = "n/a" if c["p50_ms"] is None else f"p50 {c['p50_ms']:5.1f} ms, p95 {c['p95_ms']:5.1f} ms"
        lines.append(f"  {name:36s} {lat}, {c['fps']:4.1f} fps, plan {c['plan_ms_mean']:5.1f} ms/tick, "
                     f"hand {c['hand_tracked']}/{c['hand_frames']}, states {c['states']}")
        lines.append("  " + " " * 36 + " stages (median ms): " + ", ".join(
            f"{k} {v:.1f}" for k, v in c["stages_ms"].items() if v is not None))
    for name, a in r["accuracy"].items():
        if a["px_median"] is None or a["mm_median"] is None:
            lines.append(f"  MediaPipe {name}: the drawn hand was not found")
            continue
        lines.append(f"  MediaPipe {name} (model_complexity {a['model_complexity']}) on the drawn hand: "
                     f"2D {a['px_median']:.1f} px median / {a['px_p95']:.1f} p95, 3D {a['mm_median']:.1f} mm median / "
                     f"{a['mm_p95']:.1f} p95 (detected {a['detected']:.0%}, triangulated {a['triangulated']:.0%})")
    return "\n".join(lines)
