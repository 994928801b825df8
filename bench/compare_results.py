"""Paired comparison of two evaluation runs on the same scenes (README "Results").

`python -m bench.compare_results RUN_A RUN_B [--json]`: RUN_A and RUN_B are `eval --out`
folders of the same tasks, seeds and scenes (e.g. the ablation prior's run and the
protocol run). DemoDiffusion of each run is taken at that run's own paper k rule (k =
0.2 where its base policy never succeeds, else 0.4; `evaluation.harness`), and RUN_B's
kinematic and DemoDiffusion are the references. Differences are averages over tasks of
per-task success rates, paired by scene, with the paired bootstrap's 95 % interval
(`evaluation.stats.bootstrap_difference`).
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from demodiffusion_core.evaluation.stats import bootstrap_average, bootstrap_difference


def outcomes(run: Path, method: str, rule: bool) -> dict[str, list[bool]]:
    """task -> outcomes in eval-seed order of `method` in `run` (DemoDiffusion at the run's rule k)."""
    k_of = {p["task"]: p["rule_k"] for p in json.loads((run / "results.json").read_text())["paper_rule"]}
    rows = sorted(csv.DictReader((run / "episodes.csv").open()), key=lambda r: int(r["eval_seed"]))
    out: dict[str, list[bool]] = {}
    for r in rows:
        if r["method"] == method and (not rule or float(r["noise_level"]) == float(k_of[r["task"]])):
            out.setdefault(r["task"], []).append(r["success"] == "True")
    return out


def compare(run_a: Path, run_b: Path) -> dict:
    """RUN_A's DemoDiffusion (rule k) against RUN_B's kinematic and DemoDiffusion (rule k)."""
    a = outcomes(run_a, "demodiffusion", rule=True)
    result = {"a": str(run_a), "b": str(run_b), "a_demodiffusion_rule": sum(sum(v) / len(v) for v in a.values()) / len(a),
              "a_demodiffusion_rule_ci95": list(bootstrap_average(a))}
    for name, method, rule in (("kinematic", "kinematic", False), ("demodiffusion_rule", "demodiffusion", True)):
        b = outcomes(run_b, method, rule)
        d, lo, hi = bootstrap_difference(a, b)
        result[f"minus_b_{name}"] = {"difference": d, "ci95": [lo, hi]}
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_a", type=Path)
    p.add_argument("run_b", type=Path)
    args = p.parse_args()
    print(json.dumps(compare(args.run_a, args.run_b), indent=1))


if __name__ == "__main__":
    main()
