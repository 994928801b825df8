"""Refinement fidelity on the person's chunks, beside the expert's.

`python -m bench.demo_fidelity [--checkpoint CKPT ...] [--scenes 4] [--base-seed 31000]
[--draws 1] [--json]`: `bench fidelity` measures how far refinement moves the robot expert's own
chunks; DemoDiffusion refines the chunks of a retargeted human demo instead. Here each
paper task's evaluation demo (`evaluation.harness.task_demo`) is executed kinematically
(k = 0, the one executor) in `--scenes` evaluation scenes (eval stream, spread 1, 2
distractors, as `eval`), and every re-plan's retargeted chunk, with the observations
the executor conditioned on, is refined at k = 0.1, 0.2 and 0.4 with 4 noise seeds by
each checkpoint (each refinement the mean of `--draws` noise draws, default 1); the
deviation is `evaluation.fidelity`'s: the TCP after the 8 executed steps, integrated
from the joints at the re-plan, against the unrefined chunk's.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from demodiffusion_core.version import code_version

LEVELS = (0.1, 0.2, 0.4)


def demo_chunks(scenes: int, base_seed: int, n_obs_steps: int, horizon: int, tasks: tuple[str, ...] | None = None,
                demonstrator: str = "person"):
    """FidelityChunks of every re-plan of the kinematic executions of the task demos
    (`tasks`, default the eight paper tasks); `demonstrator`: who a prior conditioned
    on it is told made them (a person: the demos are the person-like human's)."""
    from demodiffusion_core.evaluation.fidelity import FidelityChunks
    from demodiffusion_core.evaluation.harness import task_demo
    from demodiffusion_core.policy.features import history
    from demodiffusion_core.rollout import ExecutorConfig, execute, features
    from demodiffusion_core.sim.episodes import episode_layout
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import TASK_CLASSES, make_task

    obs, prompts, chunks, q, names, rate = [], [], [], [], [], None
    for name in tasks or tuple(TASK_CLASSES):
        task, demo = make_task(name), task_demo(name)
        rate = demo.retargeted.rate_hz
        for seed in range(base_seed, base_seed + scenes):
            env = TaskEnv(task, episode_layout(task, seed, stream="eval", spread=1.0, distractors=2))
            frames: list[np.ndarray] = []
            try:
                episode = execute(env, demo, ExecutorConfig(method="kinematic", horizon=horizon),
                                  on_step=lambda o: frames.append(features(o)))
            finally:
                env.close()
            stacked, step = np.stack(frames), 0
            for record in episode.replans:
                obs.append(history(stacked, step, n_obs_steps))
                chunks.append(record.retargeted)
                q.append(record.observation.robot.q.copy())
                prompts.append(record.observation.prompt)
                names.append(name)
                step += len(record.executed)
    return FidelityChunks(np.stack(obs), tuple(prompts), np.stack(chunks), np.stack(q), 1.0 / float(rate), tuple(names),
                          demonstrator=demonstrator)


def run(checkpoints: list[str | None], scenes: int, base_seed: int, demonstrator: str = "person", draws: int = 1) -> dict:
    import torch

    from demodiffusion_core.evaluation.fidelity import measure_level
    from demodiffusion_core.policy.remote import open_policy

    torch.set_num_threads(1)
    start = time.perf_counter()
    policies = [open_policy(c) for c in checkpoints]
    shape = {(p.config.n_obs_steps, p.config.horizon) for p in policies}
    if len(shape) != 1:
        raise SystemExit(f"checkpoints: observation steps / horizons {sorted(shape)}, expected one for all")
    n_obs, horizon = shape.pop()
    chunks = demo_chunks(scenes, base_seed, n_obs, horizon, demonstrator=demonstrator)
    out: dict = {"scenes_per_task": scenes, "base_seed": base_seed, "chunks": len(chunks), "demonstrator": demonstrator,
                 "draws": draws, "checkpoints": {}}
    for name, policy in zip(checkpoints, policies):
        levels = {}
        for k in LEVELS:
            r = measure_level(policy, chunks, k, draws=draws)
            levels[str(k)] = {"median_mm": r.median_mm, "p90_mm": r.p90_mm,
                              "gripper_flip_fraction": r.gripper_flip_fraction, "per_task_median_mm": dict(r.per_task_median_mm)}
        out["checkpoints"][name or "bundled"] = levels
    out["seconds"] = time.perf_counter() - start
    out["code_version"] = code_version()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.demo_fidelity", description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", action="append", help="policy checkpoint (repeatable; default: the bundled prior)")
    parser.add_argument("--scenes", type=int, default=4, help="evaluation scenes per task (default 4)")
    parser.add_argument("--base-seed", type=int, default=31000, help="first eval seed (default 31000)")
    parser.add_argument("--demonstrator", choices=("person", "expert"), default="person",
                        help="who a prior trained with demonstrator conditioning is told made the chunks "
                             "(default person; other priors ignore it)")
    parser.add_argument("--draws", type=int, default=1, help="noise draws averaged per refinement (default 1, the paper's)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    if args.scenes < 1:
        parser.error(f"--scenes {args.scenes}: expected >= 1")
    if args.draws < 1:
        parser.error(f"--draws {args.draws}: expected >= 1")
    result = run(args.checkpoint or [None], args.scenes, args.base_seed, args.demonstrator, args.draws)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{result['chunks']} re-plan chunks of the eight task demos ({result['seconds']:.0f} s)")
    for name, levels in result["checkpoints"].items():
        cells = "  ".join(f"k={k}: {v['median_mm']:.1f} / {v['p90_mm']:.1f} mm" for k, v in levels.items())
        print(f"{name}: {cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
