"""Benchmark: how fast the simulator steps and renders, measured side by side in one run.

On the same compiled scene (the Panda, the table and the 4 cm test box):
- raw physics: `mujoco.mj_step` alone, steps per second;
- control steps: `SimRobot.step` with a DROID action (30 physics substeps at 1/450 s
  plus the action interface: limits, workspace Jacobian, servo targets), steps per
  second, the real-time factor (simulated seconds per wall second) and the share of
  a control step that is not physics;
- rendering: 320x240 RGB frames per second from the exterior and wrist cameras with
  shadows off (as `SimRobot.render` does), and with shadows on for comparison;
- every registered task: `TaskEnv.step` (control step plus the task's object state),
  steps per second, and the time to build its scene.
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported

import time  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from demodiffusion_core.sim.robot import SimRobot  # noqa: E402
from demodiffusion_core.sim.scene import SceneConfig, add_test_box, build_scene  # noqa: E402

WIDTH, HEIGHT = 320, 240


def _best_rate(fn, count: int, repeats: int) -> float:
    """Best of `repeats` of `count` calls to fn(i), as calls per second."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(count):
            fn(i)
        best = min(best, time.perf_counter() - start)
    return count / best


def _action(i: int) -> np.ndarray:
    """A smooth, bounded joint-velocity sweep with the gripper opening and closing."""
    phase = 2 * np.pi * i / 45
    return np.append(0.3 * np.sin(phase + np.arange(7)), 0.5 + 0.5 * np.sin(phase))


def _render_rate(robot: SimRobot, camera: str, count: int, repeats: int, shadows: bool) -> float:
    renderer = mujoco.Renderer(robot.model, height=HEIGHT, width=WIDTH)
    try:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False

        def frame(_: int) -> None:
            renderer.update_scene(robot.data, camera=camera)
            renderer.render()

        frame(0)  # warm up the context
        return _best_rate(frame, count, repeats)
    finally:
        renderer.close()


def _task_rates(repeats: int) -> dict:
    from demodiffusion_core.sim.tasks import TASK_CLASSES
    from demodiffusion_core.sim.task import TaskEnv

    rates = {}
    for name, cls in TASK_CLASSES.items():
        task = cls()
        start = time.perf_counter()
        env = TaskEnv(task, task.nominal_layout())
        build_s = time.perf_counter() - start
        env.reset()
        hold = np.zeros(8)
        rates[name] = {"control_steps_per_s": _best_rate(lambda _: env.step(hold), 30, repeats), "build_s": build_s}
        env.close()
    return rates


def run(repeats: int = 5) -> dict:
    """Time physics, control steps and rendering; returns the figures as a JSON-ready dict."""
    repeats = max(1, int(repeats))
    start = time.perf_counter()
    model = build_scene(SceneConfig(), [add_test_box])
    build_s = time.perf_counter() - start
    robot = SimRobot(model)
    raw = _best_rate(lambda _: mujoco.mj_step(model, robot.data), 1350, repeats)
    robot.reset()
    control = _best_rate(lambda i: robot.step(_action(i)), 90, repeats)
    physics_share = robot.n_substeps / raw * control
    render = {
        "exterior": _render_rate(robot, "exterior", 60, repeats, shadows=False),
        "wrist": _render_rate(robot, "wrist", 60, repeats, shadows=False),
        "exterior_shadows_on": _render_rate(robot, "exterior", 10, 1, shadows=True),
    }
    robot.close()
    control_hz = robot.config.control_hz
    return {
        "scene_build_s": build_s,
        "physics_timestep_s": model.opt.timestep,
        "substeps_per_control_step": robot.n_substeps,
        "raw_physics_steps_per_s": raw,
        "control_steps_per_s": control,
        "control_real_time_factor": control / control_hz,
        "control_overhead_fraction": 1.0 - physics_share,
        "render_size": [WIDTH, HEIGHT],
        "render_frames_per_s": render,
        "shadows_slowdown": render["exterior"] / render["exterior_shadows_on"],
        "gl_backend": os.environ.get("MUJOCO_GL"),
        "tasks": _task_rates(repeats),
        "repeats": repeats,
    }


def describe(r: dict) -> str:
    f = r["render_frames_per_s"]
    lines = [
        f"simulator, best of {r['repeats']} (scene build {1e3 * r['scene_build_s']:.0f} ms):",
        f"  raw physics      {r['raw_physics_steps_per_s']:9.0f} steps/s  "
        f"(timestep {1e3 * r['physics_timestep_s']:.3f} ms)",
        f"  control steps    {r['control_steps_per_s']:9.1f} steps/s  ({r['substeps_per_control_step']} substeps each; "
        f"{r['control_real_time_factor']:.1f}x real time; {100 * r['control_overhead_fraction']:.0f}% not physics)",
        f"  render {r['render_size'][0]}x{r['render_size'][1]}, shadows off: exterior {f['exterior']:.0f} frames/s, "
        f"wrist {f['wrist']:.0f} frames/s",
        f"  render with shadows on: exterior {f['exterior_shadows_on']:.0f} frames/s "
        f"({r['shadows_slowdown']:.1f}x slower)  [MUJOCO_GL={r['gl_backend']}]",
    ]
    for name, t in r["tasks"].items():
        lines.append(f"  task {name:22s} {t['control_steps_per_s']:7.1f} control steps/s "
                     f"(build {1e3 * t['build_s']:.0f} ms)")
    if not r["tasks"]:
        lines.append("  no tasks registered: per-task figures skipped")
    return "\n".join(lines)
