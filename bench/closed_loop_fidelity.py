"""How far refinement moves the executed path of a person's demo, closed loop.

`python -m bench.closed_loop_fidelity [--checkpoint CKPT] [--scenes 2] [--base-seed 900000]
[--open-loop 8,1] [--json]`: `bench.demo_fidelity` refines each re-plan chunk of a kinematic
execution once, open loop. Here the whole episode runs through the executor instead: each
paper task's evaluation demo (`evaluation.harness.task_demo`) is executed kinematically and
with DemoDiffusion at k = 0.2 and 0.4, at each `--open-loop` (actions per re-plan), in
`--scenes` scenes of the eval stream (spread 1, 2 distractors) from `--base-seed` (900000,
the fidelity range, disjoint from every success run; successes are not recorded). The
deviation at a step is the distance between the TCP of the refined episode and that of the
kinematic episode of the same scene and open loop at that step (`path_deviation`); it
is reported as the median and 90th percentile over all steps of all episodes, and the
median over episodes of each episode's largest deviation, in mm.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from demodiffusion_core.version import code_version

LEVELS = (0.2, 0.4)


def path_deviation(path: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(T,) distances (m) between two TCP paths, (T_a, 3) and (T_b, 3) in metres, step by
    step over their common length T = min(T_a, T_b)."""
    n = min(len(path), len(reference))
    return np.linalg.norm(np.asarray(path)[:n] - np.asarray(reference)[:n], axis=-1)


def summarize(deviations: list[np.ndarray]) -> dict:
    """Median / p90 over every step, and the median of each episode's largest deviation, in mm."""
    steps = 1e3 * np.concatenate(deviations)
    return {"median_mm": float(np.median(steps)), "p90_mm": float(np.percentile(steps, 90)),
            "episode_max_median_mm": float(np.median([1e3 * d.max() for d in deviations]))}


def run(checkpoint: str | None, scenes: int, base_seed: int, open_loops: tuple[int, ...],
        tasks: tuple[str, ...] | None = None) -> dict:
    import torch
    from tqdm import tqdm

    from demodiffusion_core.evaluation.harness import task_demo
    from demodiffusion_core.policy.remote import open_policy
    from demodiffusion_core.rollout import ExecutorConfig, execute
    from demodiffusion_core.sim.episodes import episode_layout
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import TASK_CLASSES, make_task

    torch.set_num_threads(1)
    start = time.perf_counter()
    policy = open_policy(checkpoint)
    names = tasks or tuple(TASK_CLASSES)
    deviations: dict[tuple[int, float], list[np.ndarray]] = {(n, k): [] for n in open_loops for k in LEVELS}
    per_task: dict[tuple[int, float], dict[str, list[np.ndarray]]] = {key: {} for key in deviations}
    demos = {name: (make_task(name), task_demo(name)) for name in names}  # one demo per task, synthesized once
    jobs = [(name, seed, n) for name in names for seed in range(base_seed, base_seed + scenes) for n in open_loops]
    for name, seed, n in tqdm(jobs, desc="closed-loop fidelity", unit="scene"):
        task, demo = demos[name]

        def path(method: str, k: float) -> np.ndarray:
            env = TaskEnv(task, episode_layout(task, seed, stream="eval", spread=1.0, distractors=2))
            try:
                config = ExecutorConfig(method=method, noise_level=k, horizon=policy.config.horizon, open_loop=n, seed=seed)
                return execute(env, demo, config, policy if method != "kinematic" else None).tcp_path
            finally:
                env.close()

        reference = path("kinematic", 0.0)
        for k in LEVELS:
            d = path_deviation(path("demodiffusion", k), reference)
            deviations[(n, k)].append(d)
            per_task[(n, k)].setdefault(name, []).append(d)
    out: dict = {"checkpoint": checkpoint or "bundled", "scenes_per_task": scenes, "base_seed": base_seed,
                 "tasks": list(names), "open_loop": {}}
    for (n, k), ds in deviations.items():
        cell = summarize(ds) | {"per_task_median_mm": {t: summarize(v)["median_mm"] for t, v in per_task[(n, k)].items()}}
        out["open_loop"].setdefault(str(n), {})[str(k)] = cell
    out["episodes"] = len(jobs) * (1 + len(LEVELS))
    out["seconds"] = time.perf_counter() - start
    out["code_version"] = code_version()
    return out


def _counts(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated whole numbers, e.g. 8,1") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected whole numbers >= 1, e.g. 8,1")
    return values


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.closed_loop_fidelity", description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", help="policy checkpoint (default: the bundled prior)")
    parser.add_argument("--scenes", type=int, default=2, help="eval-stream scenes per task (default 2)")
    parser.add_argument("--base-seed", type=int, default=900000, help="first scene seed (default 900000)")
    parser.add_argument("--open-loop", type=_counts, default=(8, 1), help="actions per re-plan to compare (default 8,1)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    if args.scenes < 1:
        parser.error(f"--scenes {args.scenes}: expected >= 1")
    result = run(args.checkpoint, args.scenes, args.base_seed, args.open_loop)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{result['episodes']} episodes of the eight task demos ({result['seconds']:.0f} s); TCP against kinematic")
    for n, levels in result["open_loop"].items():
        cells = "  ".join(f"k={k}: {v['median_mm']:.1f} / {v['p90_mm']:.1f} mm (episode max {v['episode_max_median_mm']:.1f})"
                          for k, v in levels.items())
        print(f"{n} per re-plan: {cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
