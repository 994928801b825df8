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
    return _save_png(fig, path)


#: Colours of the priors' marks: matplotlib's cycle without its grey (C7), which is kinematic's.
PRIOR_COLOURS: tuple[str, ...] = tuple(f"C{i}" for i in range(10) if i != 7)


#: The bars `plot_pooled_priors` draws per prior: (summary key, label).
POOLED_BARS: tuple[tuple[str, str], ...] = (("policy", "base policy"), ("demodiffusion_rule", "DemoDiffusion (paper's k)"))


def pooled_bars(pooled: dict[str, dict]) -> dict[str, dict]:
    """The summaries `plot_pooled_priors` draws as bars, by label: "kinematic" (from the
    first prior's summary), then "<prior> / <bar label>" for each prior and `POOLED_BARS`
    entry (each a --pool summary: success_rate, ci95, per_task)."""
    first = next(iter(pooled.values()))
    bars = {"kinematic": first["kinematic"]}
    for name, p in pooled.items():
        for key, label in POOLED_BARS:
            bars[f"{name} / {label}"] = p[key]
    return bars


def pooled_bar_values(pooled: dict[str, dict], tasks: list[str]) -> dict[str, np.ndarray]:
    """Bar heights (%) of `plot_pooled_priors`, by `pooled_bars` label, each
    (len(tasks) + 1,): the tasks, then the average over tasks."""
    return {label: 100 * np.array([s["per_task"][t] for t in tasks] + [s["success_rate"]])
            for label, s in pooled_bars(pooled).items()}


def plot_pooled_priors(pooled: dict[str, dict], path: str | os.PathLike, title: str = "") -> Path:
    """Per-task success (%) of kinematic retargeting, and of each prior's base policy and
    DemoDiffusion at the paper's rule, side by side; the average group has the 95 %
    bootstrap intervals. `pooled`: prior name -> `bench.compare_results --pool` output
    (the same scenes for every prior)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not pooled:
        raise ValueError("pooled: no prior given, expected at least one pooled summary")
    first = next(iter(pooled.values()))
    tasks = list(first["kinematic"]["per_task"])
    values = pooled_bar_values(pooled, tasks)
    cis = {label: s["ci95"] for label, s in pooled_bars(pooled).items()}
    x = np.arange(len(tasks) + 1)
    width = 0.8 / len(values)
    fig, ax = plt.subplots(figsize=(11, 4.5), dpi=100)
    for i, (label, v) in enumerate(values.items()):
        pos = x - 0.4 + (i + 0.5) * width
        colour = "0.55" if label == "kinematic" else PRIOR_COLOURS[(i - 1) % len(PRIOR_COLOURS)]
        ax.bar(pos, v, width, label=label, color=colour)
        lo, hi = (100 * np.asarray(cis[label]))
        ax.errorbar(pos[-1], v[-1], yerr=[[v[-1] - lo], [hi - v[-1]]], color="k", capsize=3, lw=1)
    ax.axvline(len(tasks) - 0.5, color="0.3", lw=1)
    ax.set_xticks(x, tasks + ["average"], rotation=20, ha="right", fontsize=8)
    ax.set_ylim(0, 105), ax.set_ylabel("success (%)")
    ax.set_title(title or "success per task, pooled scenes")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save_png(fig, path)


def spread_reads(pooled: dict) -> list[tuple[str, str, str]]:
    """The success reads of a pooled summary that `plot_spread` draws and
    `bench.compare_results.spread` tabulates, as (name, label, key path): the base policy,
    each DemoDiffusion k in increasing order, then the paper's rule."""
    levels = sorted(pooled["demodiffusion"], key=float)
    return ([("policy", "base policy", "policy")]
            + [(f"demodiffusion_{k}", f"k = {k}", f"demodiffusion/{k}") for k in levels]
            + [("demodiffusion_rule", "paper's rule", "demodiffusion_rule")])


def spread_points(pooled: dict[str, dict]) -> dict[str, tuple[str, dict[str, tuple[float, float, float]]]]:
    """read name -> (label, prior -> (success, 95 % low, high) in %, averaged over tasks),
    for the reads of `spread_reads` that every prior has (`pooled`: prior -> --pool summary)."""
    first = next(iter(pooled.values()))
    out: dict[str, tuple[str, dict[str, tuple[float, float, float]]]] = {}
    for name, label, path in spread_reads(first):
        points = {}
        for prior, p in pooled.items():
            node = p
            for key in path.split("/"):
                node = node.get(key) if isinstance(node, dict) else None
            if node is not None:
                points[prior] = (100 * node["success_rate"], 100 * node["ci95"][0], 100 * node["ci95"][1])
        if len(points) == len(pooled):
            out[name] = (label, points)
    return out


def plot_spread(pooled: dict[str, dict], path: str | os.PathLike, title: str = "") -> Path:
    """Average success (%) of each prior per read (base policy, each k, the paper's rule)
    as a dot with its 95 % bootstrap interval, beside kinematic retargeting's (a band: the
    first prior's; every prior ran the same scenes). For telling several trainings of one
    recipe apart (docs/protocol.md, amendment 15). `pooled`: prior -> --pool summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not pooled:
        raise ValueError("pooled: no prior given, expected at least one pooled summary")
    points = spread_points(pooled)
    kin = next(iter(pooled.values()))["kinematic"]
    fig, ax = plt.subplots(figsize=(10, 4.5), dpi=100)
    ax.axhspan(100 * kin["ci95"][0], 100 * kin["ci95"][1], color="0.85", zorder=0)
    ax.axhline(100 * kin["success_rate"], color="0.45", lw=1.5, label="kinematic retargeting (95 % band)")
    width = 0.7 / len(pooled)
    for j, name in enumerate(pooled):
        xs = np.arange(len(points)) - 0.35 + (j + 0.5) * width
        v = np.array([by_prior[name] for _, by_prior in points.values()])
        ax.errorbar(xs, v[:, 0], yerr=[v[:, 0] - v[:, 1], v[:, 2] - v[:, 0]], fmt="o", ms=6, capsize=3,
                    color=PRIOR_COLOURS[j % len(PRIOR_COLOURS)], label=name)
    ax.set_xticks(np.arange(len(points)), [label for label, _ in points.values()])
    ax.set_ylim(0, max(60.0, 5 + max(p[2] for _, by_prior in points.values() for p in by_prior.values())))
    ax.set_ylabel("success, average over tasks (%)")
    ax.set_title(title or "success per read, pooled scenes")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save_png(fig, path)


def transition_keys(pooled: dict) -> list[str]:
    """The `<name>_versus_kinematic` entries of a pooled summary: each DemoDiffusion k in
    increasing order, then the paper's rule."""
    levels = sorted(pooled["demodiffusion"], key=float)
    return [f"demodiffusion_{k}_versus_kinematic" for k in levels] + ["demodiffusion_rule_versus_kinematic"]


def plot_transitions(pooled: dict, path: str | os.PathLike, title: str = "") -> Path:
    """Per task, the scenes DemoDiffusion rescued (up: kinematic retargeting failed there,
    refinement succeeded) and lost (down: the reverse), one bar pair per k and for the
    paper's rule, in scenes. `pooled`: a `bench.compare_results --pool` output."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = transition_keys(pooled)
    tasks = list(pooled["kinematic"]["per_task"])
    x = np.arange(len(tasks))
    width = 0.8 / len(keys)
    fig, ax = plt.subplots(figsize=(11, 4.5), dpi=100)
    for i, key in enumerate(keys):
        t = pooled[key]
        label = "paper's rule" if "rule" in key else f"k = {key.split('_')[1]}"
        pos = x - 0.4 + (i + 0.5) * width
        ax.bar(pos, [t["per_task"][task]["rescued"] for task in tasks], width, color=f"C{i}",
               label=f"{label}: +{t['rescued']} rescued, -{t['lost']} lost of {t['scenes']}")
        ax.bar(pos, [-t["per_task"][task]["lost"] for task in tasks], width, color=f"C{i}", alpha=0.45)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(x, tasks, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("scenes: rescued (up) / lost (down)")
    ax.set_title(title or "DemoDiffusion against kinematic retargeting, scene by scene")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save_png(fig, path)


def _save_png(fig, path: str | os.PathLike) -> Path:
    """Lay out, write atomically as PNG, close the figure; the written path."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out = atomic_write(path, lambda f: fig.savefig(f, format="png"))
    plt.close(fig)
    return out
