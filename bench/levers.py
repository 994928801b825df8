"""The refinement-fidelity levers, one at a time (issue 12): why a prior moved a correct chunk.

Every variant is trained with the same budget on the same small dataset of the eight
paper tasks' expert episodes (480 episodes, "train" stream, seed 0), then measured by
`bench fidelity`'s measurement on the same held-out expert episodes (the "eval" stream
from seed 900000 on). The first three rows differ in the normalization only, and each
row after "std" differs from "std" in one field, so each row measures one lever:

    minmax     min-max action normalization (the old recipe)
    quantile   1st..99th percentile normalization (openpi's pi0-FAST / pi0.5 choice)
    std        z-score normalization (openpi's pi0 choice): the new default
    std-x0     z-score, the network predicting the clean chunk instead of the noise
    std-position  z-score, the network modelling each chunk as joint displacements
               from its start (`action_representation: position`); sample/refine
               still return velocity chunks, so the measurement is unchanged
    std-h16    z-score with horizon 16 (the executor still runs 8 open-loop, and
               the deviation is measured after those 8)
    std-wide   z-score with every U-Net level 1.5x as wide (`--config default-wide`:
               2.25x the parameters): the network-size lever
    std-lownoise  z-score with half of each batch's training timesteps drawn from
               the schedule's lower half (`--config default-lownoise`), where
               refinement denoises at k < 0.5: the low-noise lever

Training length is measured on the bundled prior's own run instead (its EMA weights
every 1500 steps; README "Refinement fidelity"). About 7-15 minutes a variant on one
core: `demodiffusion bench levers --json` (or `make levers`) runs all of them;
`--variants std,std-position` a subset, `--data DIR` an existing dataset folder.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

from bench.fidelity import EPISODES_PER_TASK, OPEN_LOOP, _expert_episodes
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.evaluation.fidelity import LEVELS, chunks_from_episodes, measure_fidelity
from demodiffusion_core.version import code_version

#: name -> config overrides of the "default" config.
VARIANTS: dict[str, dict] = {
    "minmax": {"action_normalization": "minmax", "clip_sample": 1.0},
    "quantile": {"action_normalization": "quantile", "clip_sample": 3.0},
    "std": {"action_normalization": "std", "clip_sample": 5.0},
    "std-x0": {"action_normalization": "std", "clip_sample": 5.0, "prediction": "sample"},
    "std-position": {"action_normalization": "std", "clip_sample": 5.0, "action_representation": "position"},
    "std-h16": {"action_normalization": "std", "clip_sample": 5.0, "horizon": 16},
    "std-wide": {"action_normalization": "std", "clip_sample": 5.0, "down_dims": (96, 192, 384)},
    "std-lownoise": {"action_normalization": "std", "clip_sample": 5.0, "low_noise_fraction": 0.5},
}
DATASET_EPISODES = 480
TRAIN_STEPS = 1500


def select_variants(variants: str | None) -> dict[str, dict]:
    """The VARIANTS named in a comma-separated list (None or "all": every one, in order)."""
    if variants is None or variants.strip() == "all":
        return dict(VARIANTS)
    names = [n.strip() for n in variants.split(",") if n.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not names:
        raise ValidationError(f"--variants: unknown {', '.join(unknown) or '(none given)'}, "
                              f"expected a comma-separated list of {', '.join(VARIANTS)}")
    return {n: VARIANTS[n] for n in dict.fromkeys(names)}


def run(repeats: int = 1, *, data: Path | None = None, variants: str | None = None) -> dict:
    """Train the chosen variants (default: all) on `data` (default: a fresh 480-episode
    paper-task dataset) and measure their fidelity; `repeats` is unused."""
    from demodiffusion_core.policy.checkpoint import load_policy
    from demodiffusion_core.policy.config import get_config
    from demodiffusion_core.policy.train import train
    from demodiffusion_core.sim.dataset import DatasetConfig, generate_dataset

    del repeats
    chosen = select_variants(variants)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(data) if data else Path(tmp) / "data"
        if data is None:
            generate_dataset(folder, DatasetConfig(episodes=DATASET_EPISODES, seed=0, family="paper", workers=2))
        episodes = _expert_episodes(EPISODES_PER_TASK)
        rows = {}
        for name, overrides in chosen.items():
            config = get_config("default").with_(train_steps=TRAIN_STEPS, **overrides)
            ckpt = Path(tmp) / f"{name}.ckpt"
            result = train(config, folder, ckpt)
            policy, _ = load_policy(ckpt)
            c = policy.config
            chunks = chunks_from_episodes(episodes, c.horizon, c.n_obs_steps, OPEN_LOOP)
            fid = measure_fidelity(policy, chunks, LEVELS, seeds=4, open_loop=OPEN_LOOP)
            rows[name] = {"overrides": overrides, "final_loss": result.final_loss, "train_seconds": result.seconds,
                          "tcp_deviation_mm": fid["tcp_deviation_mm"],
                          "gripper_flip_fraction": fid["gripper_flip_fraction"],
                          "per_task_median_mm_at_0.2": fid["per_task_median_mm"]["0.2"],
                          "horizon": c.horizon, "chunks": fid["chunks"]}
    return {"variants": rows, "train_steps": TRAIN_STEPS, "dataset_episodes": DATASET_EPISODES,
            "data": str(data) if data else None, "held_out_episodes": len(episodes),
            "threads": torch.get_num_threads(), "code_version": code_version(),
            "seconds": time.perf_counter() - start}


def describe(r: dict) -> str:
    lines = [f"fidelity levers ({r['train_steps']} training steps each on {r['dataset_episodes']} paper-task episodes): "
             "TCP deviation median / p90, mm"]
    for name, row in r["variants"].items():
        cells = "  ".join(f"k={k}: {d['median']:5.1f} / {d['p90']:5.1f}" for k, d in row["tcp_deviation_mm"].items())
        lines.append(f"  {name:12s} {cells}")
    lines.append(f"  ({r['seconds'] / 60:.0f} min)")
    return "\n".join(lines)
