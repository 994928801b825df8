"""`demodiffusion rollout`: one evaluation scene of a task, every method side by side."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.output import emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rollout", help="run kinematic / policy / DemoDiffusion on one simulated scene",
                       description="Synthesize the task's human demo, retarget it, and execute each method "
                       "closed-loop on one evaluation scene; optionally plot the TCP paths.")
    p.add_argument("--task", required=True, help="task name (see `demodiffusion sim tasks`)")
    p.add_argument("--methods", default="kinematic,policy,demodiffusion", help="comma-separated methods")
    p.add_argument("--noise-level", type=float, default=0.4, help="k = s*/S for demodiffusion (default 0.4)")
    p.add_argument("--seed", type=int, default=0, help="evaluation scene seed ('eval' stream)")
    p.add_argument("--checkpoint", type=Path, help="policy checkpoint (default: the bundled policy)")
    p.add_argument("--policy", metavar="ws://HOST:PORT", help="use a remote policy server (`demodiffusion policy serve`) "
                   "instead of a checkpoint, for every method")
    p.add_argument("--draws", type=int, default=1, help="noise draws averaged per refined chunk (1: the paper's method)")
    p.add_argument("--open-loop", type=int, default=8, help="actions executed per re-plan (default 8; 1: every step)")
    p.add_argument("--plot", type=Path, help="write the TCP paths of every method as a PNG")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time

    from demodiffusion_core.evaluation.harness import task_demo
    from demodiffusion_core.policy.remote import open_policy
    from demodiffusion_core.rollout import ExecutorConfig, execute
    from demodiffusion_core.sim.episodes import episode_layout
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task

    start = time.perf_counter()
    task = make_task(args.task)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    configs = [ExecutorConfig(method=m, noise_level=args.noise_level, seed=args.seed, draws=args.draws,
                               open_loop=args.open_loop)  # type: ignore[arg-type]
               for m in methods]
    policy = None
    if any(c.noise_level > 0 for c in configs):
        policy = open_policy(args.policy or args.checkpoint)
    demo = task_demo(task.name)
    layout = episode_layout(task, args.seed, stream="eval")
    episodes, results = [], []
    for config in configs:
        env = TaskEnv(task, layout)
        try:
            episode = execute(env, demo, config, policy)
        finally:
            env.close()
        label = config.method if config.method != "demodiffusion" else f"demodiffusion k={config.noise_level:g}"
        episodes.append((label, episode))
        results.append({"method": config.method, "noise_level": config.noise_level, "success": episode.success,
                        "steps": episode.steps, "seconds": episode.seconds,
                        "plan_ms_mean": 1e3 * float(np.mean([r.plan_seconds for r in episode.replans]))})
    out = {"task": task.name, "prompt": task.prompt, "seed": args.seed, "demo_frames": demo.retargeted.num_frames,
           "draws": args.draws, "open_loop": args.open_loop, "rollouts": results, "seconds": time.perf_counter() - start}
    if args.plot:
        from demodiffusion_core.evaluation.rollout_plot import plot_rollouts

        out["plot"] = str(plot_rollouts(demo, episodes, args.plot, title=f"{task.name}: \"{task.prompt}\" (scene {args.seed})"))
    emit(out, args.json, _human)
    return 0


def _human(r: dict) -> str:
    lines = [f"{r['task']} (\"{r['prompt']}\"), scene {r['seed']}, demo {r['demo_frames']} frames"]
    for x in r["rollouts"]:
        lines.append(f"  {x['method']:14s} k={x['noise_level']:.2f}  {'success' if x['success'] else 'failure':8s} "
                     f"{x['steps']} steps, {x['seconds']:.1f} s, plan {x['plan_ms_mean']:.0f} ms/replan")
    if "plot" in r:
        lines.append(f"wrote {r['plot']}")
    return "\n".join(lines)
