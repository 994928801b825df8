"""Benchmark: retargeting plus IK of the bundled real demo (282 frames).

Measured side by side in one run, on the same poses:
- our pipeline (zero-phase filter, retarget, DLS IK, DROID actions), whole and per frame;
- the same with the authors' EMA filter and with no filter;
- pin-pink's differential IK (QP per step, solver daqp) on the same TCP poses, when
  installed, to show why the project uses plain DLS on pinocchio.
The target is under 0.2 s for the whole demo on a 2-core machine.
"""
from __future__ import annotations

import time
from importlib import resources

import numpy as np

from demodiffusion_core.demo import retarget_to_robot
from demodiffusion_core.hand.io import load_release_npy
from demodiffusion_core.robot.ik import IKSolver, pose_errors
from demodiffusion_core.robot.model import PandaModel
from demodiffusion_core.types import HandTrajectory, RetargetParams

TARGET_S = 0.2


def bundled_demo() -> HandTrajectory:
    """The authors' real 'close the laptop' demo shipped with the package."""
    data = resources.files("demodiffusion_core") / "data" / "closelaptop_righthand_3d_keypoints.npy"
    return load_release_npy(data.read_bytes(), label="closelaptop_righthand_3d_keypoints.npy")[0]


def _best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def pink_ik(model: PandaModel, poses: np.ndarray, q0: np.ndarray, iterations: int = 10, dt: float = 0.1) -> np.ndarray:
    """pin-pink differential IK, warm-started frame to frame: (T, 7) joints."""
    import pinocchio as pin
    import pink
    from pink.limits import ConfigurationLimit
    from pink.tasks import FrameTask

    task = FrameTask("panda_hand_tcp", position_cost=1.0, orientation_cost=1.0)
    limits = [ConfigurationLimit(model.model)]
    configuration = pink.Configuration(model.model, model.model.createData(), q0)
    out = np.empty((len(poses), 7))
    for t, pose in enumerate(poses):
        task.set_target(pin.SE3(pose))
        for _ in range(iterations):
            v = pink.solve_ik(configuration, [task], dt, solver="daqp", limits=limits, safety_break=False)
            configuration.integrate_inplace(v, dt)
        out[t] = configuration.q
    return out


def run(repeats: int = 5) -> dict:
    """Time the pipeline; returns the figures as a JSON-ready dict."""
    hand = bundled_demo()
    start = time.perf_counter()
    solver = IKSolver()
    model_load_s = time.perf_counter() - start
    retarget_to_robot(hand, solver=solver)  # warm up
    result: dict = {"frames": hand.num_frames, "model_load_s": model_load_s, "target_s": TARGET_S, "repeats": repeats}
    for smoothing in ("zero-phase", "ema", "none"):
        params = RetargetParams(smoothing=smoothing)
        whole = _best_of(lambda: retarget_to_robot(hand, params, solver), repeats)
        result[smoothing] = {"whole_s": whole, "per_frame_ms": 1e3 * whole / hand.num_frames}
    demo = retarget_to_robot(hand, solver=solver)
    poses = demo.retargeted.tcp_poses
    ik_s = _best_of(lambda: solver.solve_trajectory(poses, demo.retargeted.timestamps, 15.0), repeats)
    result["ik_only_s"] = ik_s
    result["ratio_to_target"] = result["zero-phase"]["whole_s"] / TARGET_S
    result["ik_position_error_mm_max"] = float(demo.ik.position_error.max() * 1e3)
    try:
        import pink  # noqa: F401
    except ImportError:
        result["pink"] = None
    else:
        q0 = demo.ik.joints.q[0]
        start = time.perf_counter()
        q_pink = pink_ik(solver.model, poses, q0)
        pink_s = time.perf_counter() - start
        pos, rot = pose_errors(solver.model, q_pink, poses)
        result["pink"] = {
            "ik_s": pink_s,
            "position_error_mm_median": float(np.median(pos) * 1e3),
            "rotation_error_deg_median": float(np.degrees(np.median(rot))),
            "ours_ik_s": ik_s,
            "speedup_ours_over_pink": pink_s / ik_s,
        }
    return result


def describe(r: dict) -> str:
    lines = [f"retarget + IK of the real demo ({r['frames']} frames), best of {r['repeats']}:"]
    for smoothing in ("zero-phase", "ema", "none"):
        lines.append(f"  {smoothing:10s} whole {1e3 * r[smoothing]['whole_s']:7.1f} ms   "
                     f"per frame {r[smoothing]['per_frame_ms']:.3f} ms")
    lines.append(f"  IK alone        {1e3 * r['ik_only_s']:7.1f} ms;  model load (once) {1e3 * r['model_load_s']:.1f} ms")
    lines.append(f"  target {r['target_s']} s: measured/target = {r['ratio_to_target']:.3f}")
    if r.get("pink"):
        p = r["pink"]
        lines.append(f"  pin-pink IK on the same poses: {1e3 * p['ik_s']:.1f} ms (median error "
                     f"{p['position_error_mm_median']:.3f} mm, {p['rotation_error_deg_median']:.3f} deg); "
                     f"ours is {p['speedup_ours_over_pink']:.1f}x faster")
    else:
        lines.append("  pin-pink not installed: no side-by-side IK comparison")
    return "\n".join(lines)
