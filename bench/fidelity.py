"""Benchmark: refinement fidelity, how far refinement moves an already-correct chunk.

Expert episodes of the eight paper tasks in held-out scenes (the "eval" stream from
seed 900000 on, spread 1, 2 distractors, no injected noise: scenes no training or
evaluation run uses), or the episodes of a dataset folder (`--data`). Every re-plan
chunk of the expert is refined with the policy at k = 0.1, 0.2, 0.4 and 1.0, four
noise seeds per chunk; the 8 executed joint velocities are integrated and the TCP
is taken by FK (`demodiffusion_core.evaluation.fidelity`).

Target (issue 12): at k = 0.2, median <= 3 mm and p90 <= 8 mm.
"""
from __future__ import annotations

import time
from pathlib import Path

import torch

from demodiffusion_core.evaluation.fidelity import LEVELS, chunks_from_episodes, measure_fidelity
from demodiffusion_core.version import code_version

#: First held-out seed: far from the training seeds (0..~2000) and the evaluation seeds.
HELD_OUT_SEED = 900_000
EPISODES_PER_TASK = 4
OPEN_LOOP = 8


def _expert_episodes(per_task: int) -> list[dict]:
    from demodiffusion_core.sim.dataset import episode_arrays
    from demodiffusion_core.sim.episodes import EpisodeJob, run_job, run_many
    from demodiffusion_core.sim.tasks import TASK_CLASSES

    jobs = [EpisodeJob(cls(), HELD_OUT_SEED + i, spread=1.0, distractors=2, stream="eval")
            for cls in TASK_CLASSES.values() for i in range(per_task)]
    episodes = run_many(run_job, jobs, workers=2, description="held-out expert episodes")
    return [episode_arrays(ep) for ep in episodes if ep.success]


def _dataset_episodes(folder: Path) -> list[dict]:
    from demodiffusion_core.sim.dataset import load_episode, load_manifest

    manifest = load_manifest(folder)
    return [load_episode(folder / e["file"]) for e in manifest["episodes"]]


def run(repeats: int = 1, *, data: Path | None = None, checkpoint: Path | None = None,
        episodes_per_task: int = EPISODES_PER_TASK, draws: int = 1) -> dict:
    """The fidelity figures; `repeats` is unused (one measurement, four seeds per chunk)."""
    from demodiffusion_core.policy.bundled import bundled_checkpoint_path
    from demodiffusion_core.policy.checkpoint import file_hash, load_policy

    del repeats
    start = time.perf_counter()
    path = Path(checkpoint) if checkpoint else bundled_checkpoint_path()
    policy, meta = load_policy(path)
    episodes = _dataset_episodes(Path(data)) if data else _expert_episodes(episodes_per_task)
    c = policy.config
    chunks = chunks_from_episodes(episodes, c.horizon, c.n_obs_steps, OPEN_LOOP)
    result = measure_fidelity(policy, chunks, LEVELS, seeds=4, open_loop=OPEN_LOOP, draws=draws)
    result.update({
        "episodes": len(episodes),
        "source": str(data) if data else f"8 paper tasks x {episodes_per_task}, eval stream seeds {HELD_OUT_SEED}+",
        "checkpoint": str(path),
        "checkpoint_sha256": file_hash(path),
        "training_tasks": meta.get("training_tasks", meta.get("prompts")),
        "threads": torch.get_num_threads(),
        "code_version": code_version(),
        "seconds": time.perf_counter() - start,
    })
    return result


def describe(r: dict) -> str:
    lines = [f"refinement fidelity: {r['chunks']} expert chunks of {r['episodes']} episodes ({r['source']}), "
             f"{r['seeds_per_chunk']} noise seeds each"
             + (f" (each the mean of {r['draws']} draws)" if r.get("draws", 1) > 1 else "")
             + "; TCP deviation after 8 steps:"]
    for k, d in r["tcp_deviation_mm"].items():
        lines.append(f"  k={k}: median {d['median']:6.2f} mm, p90 {d['p90']:6.2f} mm, "
                     f"gripper flips {100 * r['gripper_flip_fraction'][k]:5.1f} %")
    lines.append("  target at k=0.2: median <= 3 mm, p90 <= 8 mm")
    lines.append(f"  ({r['seconds']:.0f} s)")
    return "\n".join(lines)
