"""Where the base policy starts: the protocol's start against the ready posture.

`python -m bench.start_states [--checkpoint CKPT] [--tasks a,b] [--seeds 6] [--base-seed
31000] [--json]`: for each task's evaluation demo (`evaluation.harness.task_demo`) and
each of `--seeds` evaluation scenes (eval stream, spread 1, 2 distractors, as `eval`),
the base policy (k = 1) runs through the one executor for the demo's length twice: from
the protocol's start (the IK of the demo's first retargeted pose) and from the ready
posture (`robot.model.HOME_Q`). Printed per task: both success rates, and how far the
protocol's first TCP pose is from the ready TCP (metres, degrees). This is the
diagnostic of docs/protocol.md's amendment 1 (README "Start states").
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from demodiffusion_core.version import code_version


def run(checkpoint: str | None, tasks: list[str], seeds: int, base_seed: int) -> dict:
    import torch
    from scipy.spatial.transform import Rotation
    from tqdm import tqdm

    from demodiffusion_core.evaluation.harness import task_demo
    from demodiffusion_core.policy.remote import open_policy
    from demodiffusion_core.robot.model import HOME_Q, PandaModel
    from demodiffusion_core.rollout import ExecutorConfig, execute
    from demodiffusion_core.sim.episodes import episode_layout
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task

    torch.set_num_threads(1)
    policy = open_policy(checkpoint)
    ready = PandaModel().fk(HOME_Q)
    start = time.perf_counter()
    out: dict = {"checkpoint": checkpoint or "bundled", "seeds": list(range(base_seed, base_seed + seeds)), "tasks": {}}
    bar = tqdm(total=len(tasks) * seeds * 2, desc="start states", unit="ep")
    for name in tasks:
        task, demo = make_task(name), task_demo(name)
        first = demo.retargeted.tcp_poses[0]  # the first retargeted pose (the protocol start is its IK)
        wins: dict[str, list[bool]] = {"protocol_start": [], "ready_start": []}
        for seed in range(base_seed, base_seed + seeds):
            for mode, q0 in (("protocol_start", None), ("ready_start", HOME_Q)):
                env = TaskEnv(task, episode_layout(task, seed, stream="eval", spread=1.0, distractors=2))
                try:
                    episode = execute(env, demo, ExecutorConfig(method="policy", seed=seed,
                                                                horizon=policy.config.horizon), policy, start_q=q0)
                finally:
                    env.close()
                wins[mode].append(episode.success)
                bar.update()
        turn = Rotation.from_matrix(ready[:3, :3].T @ first[:3, :3]).magnitude()
        out["tasks"][name] = {mode: float(np.mean(v)) for mode, v in wins.items()} | {
            "first_pose_from_ready_m": float(np.linalg.norm(first[:3, 3] - ready[:3, 3])),
            "first_pose_from_ready_deg": float(np.degrees(turn)), "first_q7": float(demo.ik.joints.q[0, 6])}
    bar.close()
    for mode in ("protocol_start", "ready_start"):
        out[mode] = float(np.mean([t[mode] for t in out["tasks"].values()]))
    out["seconds"] = time.perf_counter() - start
    out["code_version"] = code_version()
    return out


def main(argv: list[str] | None = None) -> int:
    from demodiffusion_core.sim.tasks import TASK_CLASSES

    parser = argparse.ArgumentParser(prog="python -m bench.start_states", description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", help="policy checkpoint (default: the bundled prior)")
    parser.add_argument("--tasks", default="all", help="comma-separated paper tasks, or all (default)")
    parser.add_argument("--seeds", type=int, default=6, help="evaluation scenes per task (default 6)")
    parser.add_argument("--base-seed", type=int, default=31000, help="first eval seed (default 31000)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    tasks = list(TASK_CLASSES) if args.tasks == "all" else [t.strip() for t in args.tasks.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in TASK_CLASSES]
    if unknown or args.seeds < 1:
        parser.error(f"--tasks {unknown} unknown (expected {', '.join(TASK_CLASSES)})" if unknown
                     else f"--seeds {args.seeds}: expected >= 1")
    result = run(args.checkpoint, tasks, args.seeds, args.base_seed)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for name, r in result["tasks"].items():
            print(f"{name:16s} protocol start {100 * r['protocol_start']:5.1f} %  ready start "
                  f"{100 * r['ready_start']:5.1f} %  first pose {100 * r['first_pose_from_ready_m']:.1f} cm, "
                  f"{r['first_pose_from_ready_deg']:.0f} deg from ready")
        print(f"average: protocol start {100 * result['protocol_start']:.1f} %, ready start "
              f"{100 * result['ready_start']:.1f} %  ({result['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
