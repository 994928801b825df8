"""The real closelaptop demo executed in its fitted scene against the nominal scene.

`python -m bench.real_demo_scene [--seeds 5] [--noise-levels 0,0.2] [--json]`: through
the studio service (bundled policy, a temporary data folder), the authors' release demo
is imported twice: once in the task's nominal scene, once with the scene the studio
fits to its hand path (`POST /api/demos/{id}/fit-scene`, stored as `edits.scene`, as the
bundled example is). Each (scene, k, seed) is one simulated rollout; reported: success,
and the lid's hinge angle at the end (from the rollout's MCAP world: 105 deg is where
it starts, below 10 deg is closed, above 105 it was pushed open).

`--sweep`: a side experiment outside the studio (the service imports with the paper's
zero tool offset): the demo nudged up by 0 and by the fit's shut-height offset (the
hand shut the lid that far below the simulated lid's top), refitted, then executed
kinematically in that fitted scene for tool offsets 0-0.14 m along the approach axis.

`--synthetic N`: the fit against ground truth: N synthetic human demos (default capture
noise) of laptops shifted (x +-6 cm, y +-8 cm), turned (+-15 deg) and opened (95-112
deg) at random, each fitted from its captured hand alone; the position and yaw errors.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np


def run(seeds: int, noise_levels: list[float]) -> dict:
    import torch

    from demodiffusion_core.logs.rollout_log import read_rollout_log
    from server.schemas import DemoEditsPatch, RolloutRequest
    from server.service import ServiceConfig, StudioService

    torch.set_num_threads(1)
    data = (resources.files("demodiffusion_core") / "data" / "closelaptop_righthand_3d_keypoints.npy").read_bytes()
    with tempfile.TemporaryDirectory() as root, \
            StudioService(ServiceConfig(data_dir=Path(root), seed_examples=False, prefetch_previews=False)) as service:
        nominal = service.import_demo(data, "closelaptop_righthand_3d_keypoints.npy", "close_laptop", name="nominal").id
        fitted = service.import_demo(data, "closelaptop_righthand_3d_keypoints.npy", "close_laptop", name="fitted").id
        fit = service.fit_scene(fitted)
        service.edit_demo(fitted, DemoEditsPatch(scene=fit.placement))
        rows = []
        for scene, demo_id in (("nominal", nominal), ("fitted", fitted)):
            for k in noise_levels:
                for seed in range(seeds):
                    method = "kinematic" if k == 0 else "demodiffusion"
                    start = time.perf_counter()
                    job, rollout_id = service.start_rollout(RolloutRequest(demo_id=demo_id, method=method,
                                                                           noise_level=k, seed=seed))
                    done = service.wait_job(job.id, 600)
                    log = read_rollout_log(service.rollout_mcap_path(rollout_id))
                    lid = log.object_joints.get("laptop_hinge", np.array([np.nan]))
                    rows.append({"scene": scene, "noise_level": k, "seed": seed, "state": done.state,
                                 "success": bool((done.result or {}).get("success")),
                                 "lid_end_deg": float(np.degrees(lid[-1])), "lid_min_deg": float(np.degrees(lid.min())),
                                 "seconds": time.perf_counter() - start})
    summary = {}
    for r in rows:
        key = f"{r['scene']} k={r['noise_level']:g}"
        s = summary.setdefault(key, {"successes": 0, "runs": 0, "lid_end_deg": []})
        s["successes"] += r["success"]
        s["runs"] += 1
        s["lid_end_deg"].append(round(r["lid_end_deg"], 1))
    return {"fit": {"placement": {n: p.model_dump() for n, p in fit.placement.items()}, "rms_mm": fit.rms_mm,
                    "frames_used": [fit.frames_used[0], fit.frames_used[-1], len(fit.frames_used)],
                    "details": fit.details},
            "nominal_placement": {n: p.model_dump() for n, p in fit.nominal.items()},
            "summary": summary, "rollouts": rows}


def sweep(offsets=(0.0, 0.04, 0.08, 0.12, 0.14)) -> list[dict]:
    """Kinematic rollouts of the (nudged, refitted) real demo at several tool offsets."""
    import torch

    from demodiffusion_core.demo import retarget_to_robot
    from demodiffusion_core.hand.io import load_release_npy
    from demodiffusion_core.robot.ik import IKSolver
    from demodiffusion_core.rollout import ExecutorConfig, execute
    from demodiffusion_core.sim.scene_fit import fit_scene
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task
    from demodiffusion_core.types import HandTrajectory, RetargetParams

    torch.set_num_threads(1)
    data = (resources.files("demodiffusion_core") / "data" / "closelaptop_righthand_3d_keypoints.npy").read_bytes()
    raw, _ = load_release_npy(data)
    solver, task, rows = IKSolver(), make_task("close_laptop"), []
    shut = fit_scene("close_laptop", raw).details["shut_height_offset_mm"] / 1e3
    for dz in (0.0, -shut):
        hand = HandTrajectory(raw.keypoints + [0.0, 0.0, dz], raw.valid, raw.timestamps, raw.rate_hz,
                              raw.handedness, raw.confidence)
        fit = fit_scene("close_laptop", hand)
        layout = task.nominal_layout()
        layout = type(layout)(fit.placements, layout.distractors, layout.params)
        for offset in offsets:
            demo = retarget_to_robot(hand, RetargetParams(tool_offset=(0.0, 0.0, offset)), solver)
            env = TaskEnv(task, layout)
            try:
                episode = execute(env, demo, ExecutorConfig(method="kinematic", noise_level=0.0, seed=0, horizon=10,
                                                            open_loop=8), None, solver)
                lid = float(np.degrees(task.lid_angle(env)))
            finally:
                env.close()
            rows.append({"nudge_z_m": dz, "fit_rms_mm": fit.rms_mm, "contact_radius_m": fit.details["contact_radius_m"],
                         "laptop_xyz": list(fit.placements[0].pos), "tool_offset_m": offset,
                         "unreachable_frames": int((~demo.ik.reachable).sum()), "success": bool(episode.success),
                         "lid_end_deg": lid})
    return rows


def synthetic_recovery(n: int, seed: int = 7) -> dict:
    """Placement errors of the fit on `n` synthetic demos of randomly placed laptops."""
    from demodiffusion_core.sim.human import HumanDemoParams, synthesize_demo
    from demodiffusion_core.sim.scene_fit import fit_scene
    from demodiffusion_core.sim.task import Layout, Placement
    from demodiffusion_core.sim.tasks import make_task

    task, rng, rows = make_task("close_laptop"), np.random.default_rng(seed), []
    for i in range(n):
        x, y = 0.52 + rng.uniform(-0.06, 0.06), rng.uniform(-0.08, 0.08)
        yaw, lid = np.radians(rng.uniform(-15, 15)), np.radians(rng.uniform(95, 112))
        layout = Layout((Placement("laptop", (x, y, 0.0), yaw),), params=(("lid_angle", lid),))
        demo = synthesize_demo(task, HumanDemoParams(), np.random.default_rng(100 + i), layout=layout)
        fit = fit_scene(task.name, demo.hand)
        (p,) = fit.placements
        rows.append((1e3 * np.hypot(p.pos[0] - x, p.pos[1] - y), abs(np.degrees(p.yaw - yaw)), fit.rms_mm))
    a = np.asarray(rows)

    def stats(v: np.ndarray) -> dict:
        return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}

    return {"demos": n, "position_error_mm": stats(a[:, 0]), "yaw_error_deg": stats(a[:, 1]), "rms_mm": stats(a[:, 2])}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--noise-levels", default="0,0.2", help="comma-separated k (0 = kinematic)")
    p.add_argument("--sweep", action="store_true", help="the tool-offset / height side experiment instead")
    p.add_argument("--synthetic", type=int, metavar="N", help="the fit against N synthetic ground-truth scenes instead")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    if args.synthetic:
        out = synthetic_recovery(args.synthetic)
        if args.json:
            print(json.dumps(out))
            return
        for key in ("position_error_mm", "yaw_error_deg", "rms_mm"):
            v = out[key]
            print(f"{key}: median {v['median']:.2f}, p95 {v['p95']:.2f}, max {v['max']:.2f} ({out['demos']} demos)")
        return
    if args.sweep:
        rows = sweep()
        if args.json:
            print(json.dumps({"sweep": rows}))
            return
        for r in rows:
            print(f"nudge z {1e3 * r['nudge_z_m']:+.0f} mm (fit RMS {r['fit_rms_mm']:.1f} mm, contact "
                  f"{100 * r['contact_radius_m']:.1f} cm, laptop x {r['laptop_xyz'][0]:.3f}): tool offset "
                  f"{r['tool_offset_m']:.2f} m -> success {r['success']}, lid {r['lid_end_deg']:.0f} deg, "
                  f"{r['unreachable_frames']} unreachable frames")
        return
    out = run(args.seeds, [float(v) for v in args.noise_levels.split(",")])
    if args.json:
        print(json.dumps(out))
        return
    f = out["fit"]
    laptop = f["placement"]["laptop"]
    print(f"fitted laptop at {np.round(laptop['xyz'], 3).tolist()} m, yaw {laptop['yaw_deg']:.1f} deg; "
          f"RMS {f['rms_mm']:.1f} mm over frames {f['frames_used'][0]}-{f['frames_used'][1]} ({f['frames_used'][2]} used)")
    for key, s in out["summary"].items():
        print(f"{key:>18}: {s['successes']}/{s['runs']} success; lid at the end (deg): {s['lid_end_deg']}")


if __name__ == "__main__":
    main()
