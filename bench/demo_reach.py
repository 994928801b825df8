"""Where each task's evaluation demo takes the Panda: IK reach and joint-limit contact.

`python -m bench.demo_reach [--tasks all] [--variants all-fingers,thumb-index] [--json]`: for
the one synthetic demonstration of each task (`evaluation.harness.task_demo`, the demo every
evaluation retargets), retargeted with each variant, it reports the demo's length in frames,
the first frame commanding the gripper closed, the frames the IK could not reach and the
largest IK position error (mm), and, per joint, how many frames the IK solution holds within
`--tol` rad of a URDF limit. A diagnostic of the demos, not an evaluation: no method runs.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass

import numpy as np

from demodiffusion_core.robot.model import JointLimits
from demodiffusion_core.version import code_version


@dataclass(frozen=True)
class DemoReach:
    """One task's demo under one retargeting variant.

    frames: demo length; first_close: first frame commanded closed (None if never);
    unreachable: frames whose IK missed the retargeted pose; max_position_error_mm: over all
    frames; frames_at_limit: (7,) per joint, frames within tol rad of its lower or upper limit."""

    task: str
    variant: str
    frames: int
    first_close: int | None
    unreachable: tuple[int, ...]
    max_position_error_mm: float
    frames_at_limit: tuple[int, ...]


def frames_at_limit(q: np.ndarray, limits: JointLimits, tol: float) -> np.ndarray:
    """(7,) int: for joint positions q (T, 7) rad, per joint the frames within `tol` rad of
    either limit (a joint outside its limits counts as at it)."""
    q = np.asarray(q, dtype=np.float64)
    margin = np.minimum(q - limits.lower, limits.upper - q)
    return (margin < tol).sum(axis=0)


def run(tasks: list[str], variants: list[str], tol: float) -> dict:
    from demodiffusion_core.evaluation.harness import task_demo
    from demodiffusion_core.robot.model import PandaModel

    start = time.perf_counter()
    limits = PandaModel().limits
    rows = []
    for task in tasks:
        for variant in variants:
            demo = task_demo(task, variant=variant)
            closed = np.flatnonzero(demo.retargeted.closed)
            rows.append(DemoReach(
                task, variant, len(demo.retargeted.closed), int(closed[0]) if closed.size else None,
                tuple(int(f) for f in np.flatnonzero(~demo.ik.reachable)),
                float(1000 * demo.ik.position_error.max()),
                tuple(int(n) for n in frames_at_limit(demo.ik.joints.q, limits, tol))))
    return {"tol_rad": tol, "demos": [asdict(r) for r in rows], "seconds": time.perf_counter() - start,
            "code_version": code_version()}


def main(argv: list[str] | None = None) -> int:
    from demodiffusion_core.sim.tasks import task_names
    from demodiffusion_core.types import VARIANTS

    parser = argparse.ArgumentParser(prog="python -m bench.demo_reach", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default="all", help="comma-separated task names or 'all' (default)")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"retargeting variants (default {','.join(VARIANTS)})")
    parser.add_argument("--tol", type=float, default=1e-3, help="rad from a limit that counts as at it (default 1e-3)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    tasks = list(task_names()) if args.tasks == "all" else args.tasks.split(",")
    for name in tasks:
        if name not in task_names():
            parser.error(f"--tasks: unknown task {name!r}; expected 'all' or names from {', '.join(task_names())}")
    variants = args.variants.split(",")
    for v in variants:
        if v not in VARIANTS:
            parser.error(f"--variants: unknown variant {v!r}; expected names from {', '.join(VARIANTS)}")
    if not args.tol > 0:
        parser.error(f"--tol {args.tol}: expected > 0")
    result = run(tasks, variants, args.tol)
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{'task':<16} {'variant':<12} frames close  unreachable (max IK error)   frames at a limit, joints 1-7")
    for r in result["demos"]:
        bad = f"{len(r['unreachable'])} ({r['max_position_error_mm']:.1f} mm)"
        print(f"{r['task']:<16} {r['variant']:<12} {r['frames']:>6} {str(r['first_close']):>5}  {bad:<27} "
              f"{' '.join(f'{n:>3}' for n in r['frames_at_limit'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
