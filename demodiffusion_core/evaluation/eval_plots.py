"""Evaluation plots: success against the noise level k (the paper's Fig. 3)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from demodiffusion_core.atomic import atomic_write


def sweep_curves(rows: list[dict]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """task -> (k, success mean, success std over seed groups), k ascending; kinematic
    rows give k = 0, policy rows k = 1."""
    curves: dict[str, list[tuple[float, float, float]]] = {}
    for r in rows:
        curves.setdefault(r["task"], []).append((float(r["noise_level"]), r["success_rate"], r.get("success_std", 0.0)))
    out = {}
    for task, points in curves.items():
        points.sort()
        k, m, s = (np.array(v) for v in zip(*points))
        out[task] = (k, m, s)
    return out


def plot_success_vs_noise(rows: list[dict], path: str | os.PathLike, title: str = "") -> Path:
    """Success rate against k = s*/S per task (thin) and averaged over tasks (thick,
    with the spread over seed groups), k = 0 marked kinematic, k = 1 base policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = sweep_curves(rows)
    fig, ax = plt.subplots(figsize=(8, 5), dpi=100)
    for i, (task, (k, m, _)) in enumerate(sorted(curves.items())):
        ax.plot(k, 100 * m, "o-", lw=1, ms=3, alpha=0.6, color=f"C{i % 10}", label=task)
    common = sorted(set.intersection(*(set(k.tolist()) for k, _, _ in curves.values()))) if curves else []
    if common:
        avg = [np.mean([m[list(k).index(c)] for k, m, _ in curves.values()]) for c in common]
        std = [np.mean([s[list(k).index(c)] for k, _, s in curves.values()]) for c in common]
        ax.errorbar(common, 100 * np.array(avg), yerr=100 * np.array(std), fmt="s-", color="k", lw=2.5, ms=6,
                    capsize=3, label="average over tasks")
    for x, name in ((0.0, "kinematic retargeting"), (1.0, "base policy")):
        ax.axvline(x, color="0.5", ls="--", lw=1)
        ax.text(x, 102, name, ha="center", va="bottom", fontsize=8, color="0.3")
    ax.set_xlim(-0.05, 1.05), ax.set_ylim(-3, 108)
    ax.set_xlabel("noise level k = s*/S"), ax.set_ylabel("success (%)")
    ax.set_title(title or "success against the noise level")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    out = atomic_write(path, lambda f: fig.savefig(f, format="png"))
    plt.close(fig)
    return out
