"""Paired comparison of two evaluation runs on the same scenes (README "Results").

`python -m bench.compare_results RUN_A RUN_B [--json]`: RUN_A and RUN_B are `eval --out`
folders of the same tasks, seeds and scenes (e.g. the ablation prior's run and the
protocol run). DemoDiffusion of each run is taken at that run's own paper k rule (k =
0.2 where its base policy never succeeds, else 0.4; `evaluation.harness`), and RUN_B's
kinematic and DemoDiffusion are the references. Differences are averages over tasks of
per-task success rates, paired by scene, with the paired bootstrap's 95 % interval
(`evaluation.stats.bootstrap_difference`).

`python -m bench.compare_results --pool RUN [RUN ...]`: the runs are one method set on
disjoint scenes (e.g. two fresh seed sets); their episodes are pooled per task, the paper
k rule is read on the pooled base-policy outcomes (k = 0.2 where it never succeeds, else
0.4), and DemoDiffusion at that k, kinematic, the base policy and DemoDiffusion at every
evaluated k are reported with 95 % intervals, with the paired differences from
kinematic (docs/protocol.md, amendment 2), and for each the scenes refinement rescued
(kinematic failed, DemoDiffusion succeeded) and lost (the reverse), per task.

`python -m bench.compare_results --pool RUN [RUN ...] --against RUN [RUN ...]`: two priors'
runs on the same scene sets (given in the same order), each pooled with its own rule as
above; the first's DemoDiffusion (rule) against the second's, paired by scene, with the
first's kinematic checked to match the second's one for one (docs/protocol.md, amendment 5);
also the paired difference at each k both sides ran, and the scenes where the first's rule
succeeded and the second's failed ("rescued") and the reverse ("lost"). With `--same-prior`
the two sides are refinement variants of one prior (e.g. `eval --draws 8` against the
paper's single draw; amendment 7): only one side needs base-policy rows, and the rule read
on that base policy (the first side's if both have it) is used for both. If the sides ran
different executors (`eval --open-loop`; amendment 8), their kinematic outcomes may differ:
the first side's rule is then also compared with its own kinematic baseline, and the two
kinematic baselines with each other. Every comparison also reports the better baseline
(the highest average of either side's kinematic and the base policy, the first side's if it
has one) and the first side's rule against it.

`python -m bench.compare_results --identical RUN_A RUN_B`: the same eval command run twice
(e.g. at two commits); reports whether every episode's success and step count match, with
the commits each run recorded (`make results` reproducibility, README "Results").

`python -m bench.compare_results --plot PNG POOLED.json [POOLED.json ...] [--labels A,B] [--title T]`:
draws pooled summaries (the JSON that --pool prints) of priors run on the same scenes side
by side, per task (`evaluation.eval_plots.plot_pooled_priors`). `--spread-plot PNG` instead draws each prior's
average per read (base policy, each k, the rule) with its 95 % interval, beside kinematic
retargeting's band (`evaluation.eval_plots.plot_spread`).

`python -m bench.compare_results --spread POOLED.json POOLED.json [...] [--labels A,B,...]`:
pooled summaries (--pool's JSON) of several trainings of one recipe on the same scenes
(e.g. `train --seed`; docs/protocol.md, amendment 15): for the rule, each k, the base policy
and the rule's margin over kinematic, each training's success, their mean, sample standard
deviation and range (percentage points), and the rule's k per task of each training; the
trainings' kinematic outcomes must agree (`spread`).

With `--versus POOLED.json [...] [--versus-labels ...]`, the trainings of a second recipe on
the same scenes: each recipe's spread, and per read the difference of their means with
Student's 95 % interval over trainings (`recipe_difference`; docs/protocol.md, amendment 16).

`python -m bench.compare_results --transitions-plot PNG POOLED.json [--title T]`: draws one
pooled summary's rescued and lost scenes per task, for each k and the rule
(`evaluation.eval_plots.plot_transitions`).
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from demodiffusion_core.evaluation.eval_plots import spread_points
from demodiffusion_core.evaluation.rule import paper_rule_k
from demodiffusion_core.evaluation.stats import bootstrap_average, bootstrap_difference
from demodiffusion_core.version import code_version


def episodes(run: Path, method: str, k: float | None = None) -> dict[str, list[bool]]:
    """task -> outcomes in eval-seed order of `method` (at noise level k, when given) in `run`."""
    rows = sorted(csv.DictReader((run / "episodes.csv").open()), key=lambda r: int(r["eval_seed"]))
    out: dict[str, list[bool]] = {}
    for r in rows:
        if r["method"] == method and (k is None or float(r["noise_level"]) == k):
            out.setdefault(r["task"], []).append(r["success"] == "True")
    return out


def pooled(runs: list[Path], method: str, k: float | None = None) -> dict[str, list[bool]]:
    """task -> outcomes of `method` (at k) over `runs`, run by run in eval-seed order."""
    parts = [episodes(run, method, k) for run in runs]
    return {t: [o for part in parts for o in part[t]] for t in parts[0]}


def rule_from_policy(policy: dict[str, list[bool]]) -> dict[str, float]:
    """task -> the paper's k, read on the base policy's pooled outcomes."""
    return {t: paper_rule_k(any(v)) for t, v in policy.items()}


def pooled_rule(runs: list[Path], rule_k: dict[str, float] | None = None) -> tuple[dict[str, float], dict[str, list[bool]]]:
    """The paper's k per task read on the pooled base policy (or `rule_k`, when given: a
    rule read on another run set of the same prior), and DemoDiffusion's pooled outcomes at
    that k."""
    if rule_k is None:
        rule_k = rule_from_policy(pooled(runs, "policy", 1.0))
    by_k = {k: pooled(runs, "demodiffusion", k) for k in set(rule_k.values())}
    return rule_k, {t: by_k[k][t] for t, k in rule_k.items()}


def task_average(outcomes: dict[str, list[bool]]) -> float:
    """The success rate averaged over tasks (each task's own rate, equally weighted)."""
    return sum(sum(v) / len(v) for v in outcomes.values()) / len(outcomes)


def transitions(refined: dict[str, list[bool]], kinematic: dict[str, list[bool]]) -> dict:
    """Per task and in all, the scenes refinement rescued (kinematic failed, refined
    succeeded) and lost (kinematic succeeded, refined failed), paired scene by scene."""
    per_task = {t: {"rescued": sum(r and not k for r, k in zip(refined[t], kinematic[t])),
                    "lost": sum(k and not r for r, k in zip(refined[t], kinematic[t]))} for t in kinematic}
    return {"rescued": sum(v["rescued"] for v in per_task.values()), "lost": sum(v["lost"] for v in per_task.values()),
            "scenes": sum(len(v) for v in kinematic.values()), "per_task": per_task}


def open_loop(run: Path) -> int:
    """Actions executed per re-plan in `run` (its results.json config; 8, the default, for
    runs that predate the option)."""
    return int(json.loads((run / "results.json").read_text()).get("config", {}).get("open_loop", 8))


def demodiffusion_levels(runs: list[Path]) -> list[float]:
    """The DemoDiffusion noise levels k that any of `runs` evaluated, in increasing order."""
    return sorted({float(r["noise_level"]) for run in runs for r in csv.DictReader((run / "episodes.csv").open())
                   if r["method"] == "demodiffusion"})


def pool(runs: list[Path]) -> dict:
    """The pooled summary of `runs` (see the module docstring)."""
    def summary(o: dict[str, list[bool]]) -> dict:
        return {"success_rate": task_average(o), "ci95": list(bootstrap_average(o)),
                "per_task": {t: sum(v) / len(v) for t, v in o.items()}}

    levels = demodiffusion_levels(runs)
    kinematic, policy = pooled(runs, "kinematic", 0.0), pooled(runs, "policy", 1.0)
    if not kinematic or not policy:
        raise ValueError("the runs need kinematic and base-policy (k = 1) rows, which the pooled summary and the "
                         "paper's rule read; a refinement variant without them goes through --against ... --same-prior")
    by_k = {k: pooled(runs, "demodiffusion", k) for k in levels}
    rule_k, rule = pooled_rule(runs)
    result = {"runs": [str(r) for r in runs], "episodes_per_task": len(next(iter(kinematic.values()))),
              "kinematic": summary(kinematic), "policy": summary(policy), "rule_k": rule_k,
              "demodiffusion_rule": summary(rule), "demodiffusion": {str(k): summary(o) for k, o in by_k.items()}}
    for name, o in [("demodiffusion_rule", rule)] + [(f"demodiffusion_{k}", by_k[k]) for k in levels]:
        d, lo, hi = bootstrap_difference(o, kinematic)
        result[f"{name}_minus_kinematic"] = {"difference": d, "ci95": [lo, hi]}
        result[f"{name}_versus_kinematic"] = transitions(o, kinematic)
    return result


def compare_pooled(runs_a: list[Path], runs_b: list[Path], same_prior: bool = False) -> dict:
    """Prior A's pooled DemoDiffusion (its own rule) against prior B's, and against the
    kinematic baseline, paired by scene (see the module docstring). `same_prior`: A and B
    are two refinement variants of one prior, so only one side needs base-policy rows: the
    rule (which reads only the base policy) is read on A's if it has them, else on B's,
    and used for both."""
    if len(runs_a) != len(runs_b):
        raise ValueError(f"{len(runs_a)} runs against {len(runs_b)}, expected the same scene sets on both sides")
    kinematic_a, kinematic_b = pooled(runs_a, "kinematic", 0.0), pooled(runs_b, "kinematic", 0.0)
    executors = {side: sorted({open_loop(r) for r in runs}) for side, runs in (("a", runs_a), ("b", runs_b))}
    other_executor = executors["a"] != executors["b"]
    if kinematic_a != kinematic_b and not (same_prior and other_executor and kinematic_a):
        raise ValueError("kinematic outcomes differ between the two sides: "
                         + ("they ran different --open-loop, which only --same-prior compares" if other_executor
                            else "not the same scenes (or runs out of order)"))
    policies = {side: pooled(runs, "policy", 1.0) for side, runs in (("first", runs_a), ("second", runs_b))}
    has_policy = {side: bool(o) for side, o in policies.items()}
    if same_prior and not any(has_policy.values()):
        raise ValueError("neither side's runs have base-policy (k = 1) rows, which the paper's rule reads")
    for side, ok in has_policy.items():
        if not same_prior and not ok:
            raise ValueError(f"the {side} side's runs have no base-policy (k = 1) rows, which the paper's rule reads; "
                             "pass --same-prior if both sides are one prior")
    policy = policies["first"] or policies["second"]
    # one prior: one rule, read on whichever side has the base policy; two priors: each its own
    sources = (policy, policy) if same_prior else (policies["first"], policies["second"])
    (k_a, a), (k_b, b) = (pooled_rule(runs, rule_from_policy(o)) for runs, o in zip((runs_a, runs_b), sources))
    result = {"a": [str(r) for r in runs_a], "b": [str(r) for r in runs_b], "episodes_per_task": len(next(iter(a.values()))),
              "a_rule_k": k_a, "b_rule_k": k_b, "kinematic_matches": kinematic_a == kinematic_b,
              "same_prior": same_prior, "a_open_loop": executors["a"], "b_open_loop": executors["b"]}
    references = [("a_minus_b_demodiffusion_rule", a, b), ("a_rule_minus_kinematic", a, kinematic_b)]
    if kinematic_a != kinematic_b:  # A ran another executor: its own kinematic baseline too
        references += [("a_rule_minus_a_kinematic", a, kinematic_a), ("a_kinematic_minus_b_kinematic", kinematic_a, kinematic_b)]
        result["a_rule_versus_a_kinematic"] = transitions(a, kinematic_a)
    for name, x, ref in references:
        d, lo, hi = bootstrap_difference(x, ref)
        result[name] = {"difference": d, "ci95": [lo, hi]}
    baselines = {n: o for n, o in (("b_kinematic", kinematic_b), ("a_kinematic", kinematic_a), ("policy", policy)) if o}
    better = max(baselines, key=lambda name: task_average(baselines[name]))
    d, lo, hi = bootstrap_difference(a, baselines[better])
    result["better_baseline"] = better
    result["a_rule_minus_better_baseline"] = {"difference": d, "ci95": [lo, hi]}
    for k in demodiffusion_levels(runs_a + runs_b):
        at_a, at_b = pooled(runs_a, "demodiffusion", k), pooled(runs_b, "demodiffusion", k)
        if at_a and at_b:
            d, lo, hi = bootstrap_difference(at_a, at_b)
            result[f"a_minus_b_demodiffusion_{k}"] = {"difference": d, "ci95": [lo, hi]}
    result["a_rule_versus_b_rule"] = transitions(a, b)
    return result


def spread_values(pooled: dict[str, dict]) -> dict[str, dict[str, float]]:
    """read -> training -> its value in percentage points, for the reads every training has
    (the base policy, each k, the rule, the rule minus kinematic); `pooled` maps a label to
    its pooled summary (`pool`'s dict). Raises ValueError if fewer than two are given or
    their kinematic per-task success differs (not the same scenes)."""
    if len(pooled) < 2:
        raise ValueError(f"--spread needs the pooled summaries of two or more trainings, got {len(pooled)}")
    first = next(iter(pooled.values()))
    for label, p in pooled.items():
        if p["kinematic"]["per_task"] != first["kinematic"]["per_task"]:
            raise ValueError(f"{label}: its kinematic per-task success differs from the first's; expected "
                             "trainings run on the same scenes")
    values = {name: {t: v for t, (v, _, _) in by_prior.items()} for name, (_, by_prior) in spread_points(pooled).items()}
    values["demodiffusion_rule_minus_kinematic"] = {t: 100 * p["demodiffusion_rule_minus_kinematic"]["difference"]
                                                    for t, p in pooled.items()}
    return values


def spread(pooled: dict[str, dict]) -> dict:
    """How far trainings of one recipe spread: `pooled` maps a label to its pooled
    summary (`pool`'s dict), all on the same scenes. Per read (`spread_values`), each
    training's value and the mean, sample standard deviation (n - 1) and range over them,
    in percentage points; `rule_k` per task of each. Raises ValueError as `spread_values`."""
    values = spread_values(pooled)
    first = next(iter(pooled.values()))
    out: dict = {"trainings": list(pooled), "kinematic": 100 * first["kinematic"]["success_rate"],
                 "episodes_per_task": first["episodes_per_task"]}
    for name, by_training in values.items():
        v = list(by_training.values())
        mean = sum(v) / len(v)
        sd = (sum((x - mean) ** 2 for x in v) / (len(v) - 1)) ** 0.5
        out[name] = {"points": by_training, "mean": mean, "sd": sd, "range": max(v) - min(v)}
    out["rule_k"] = {label: p["rule_k"] for label, p in pooled.items()}
    out["rule_k_differs"] = sorted(t for t in first["rule_k"] if len({p["rule_k"][t] for p in pooled.values()}) > 1)
    return out


def recipe_difference(pooled_a: dict[str, dict], pooled_b: dict[str, dict]) -> dict:
    """Recipe A against recipe B, each given as the pooled summaries (`pool`'s dict) of two or
    more of its trainings, all on the same scenes (docs/protocol.md, amendment 16). Per read
    that both have (`spread`'s: the rule, each k, the base policy, the rule minus kinematic):
    each recipe's mean over its trainings and the difference A - B in percentage points,
    with Student's two-sample 95 % interval over trainings (the two recipes' pooled sample
    standard deviation, n_A + n_B - 2 degrees of freedom). The scenes are the same for every
    training, so the interval is over trainings on these scenes, not over scenes. Raises
    ValueError if a recipe has fewer than two trainings, a label is in both, or the
    trainings' kinematic outcomes differ."""
    from scipy.stats import t as student_t

    if set(pooled_a) & set(pooled_b):
        raise ValueError(f"{', '.join(sorted(set(pooled_a) & set(pooled_b)))}: a training named in both recipes; "
                         "expected each training in one recipe")
    reads = spread_values(pooled_a | pooled_b)  # the reads both have, and the same scenes for every training
    sa, sb = spread(pooled_a), spread(pooled_b)
    na, nb = len(pooled_a), len(pooled_b)
    df = na + nb - 2
    quantile = float(student_t.ppf(0.975, df))
    out: dict = {"a": sa, "b": sb, "df": df}
    for read in reads:
        sd = (((na - 1) * sa[read]["sd"] ** 2 + (nb - 1) * sb[read]["sd"] ** 2) / df) ** 0.5
        half = quantile * sd * (1 / na + 1 / nb) ** 0.5
        d = sa[read]["mean"] - sb[read]["mean"]
        out[f"{read}_difference"] = {"a_mean": sa[read]["mean"], "b_mean": sb[read]["mean"], "difference": d,
                                     "ci95": [d - half, d + half], "pooled_sd": sd}
    return out


def identical(run_a: Path, run_b: Path) -> dict:
    """Whether two runs of one eval command agree episode by episode (see the module docstring)."""
    def rows(run: Path) -> dict[tuple, tuple]:
        return {(r["task"], r["method"], float(r["noise_level"]), int(r["eval_seed"])): (r["success"], int(r["steps"]), r["error"])
                for r in csv.DictReader((run / "episodes.csv").open())}
    a, b = rows(run_a), rows(run_b)
    differing = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    version = lambda run: json.loads((run / "results.json").read_text()).get("code_version")  # noqa: E731
    return {"a": str(run_a), "b": str(run_b), "a_code_version": version(run_a), "b_code_version": version(run_b),
            "episodes": len(a), "identical": not differing, "differing": [list(k) for k in differing[:20]]}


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
    result = {"a": str(run_a), "b": str(run_b), "a_demodiffusion_rule": task_average(a),
              "a_demodiffusion_rule_ci95": list(bootstrap_average(a))}
    for name, method, rule in (("kinematic", "kinematic", False), ("demodiffusion_rule", "demodiffusion", True)):
        b = outcomes(run_b, method, rule)
        d, lo, hi = bootstrap_difference(a, b)
        result[f"minus_b_{name}"] = {"difference": d, "ci95": [lo, hi]}
    return result


def labelled(p: argparse.ArgumentParser, flag: str, labels: str | None, files: list[Path]) -> dict[str, dict]:
    """label -> pooled summary read from each file; the labels from `flag`'s comma-separated
    names or the file names; exits with a message if they do not name each file once."""
    names = labels.split(",") if labels else [f.stem for f in files]
    if len(names) != len(files):
        p.error(f"{flag}: {len(names)} names for {len(files)} pooled files")
    if len(set(names)) != len(names):
        p.error(f"{flag}: {','.join(names)} names a prior twice; expected one name per pooled file")
    return {name: json.loads(f.read_text()) for name, f in zip(names, files)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+", help="RUN_A RUN_B, or with --pool one or more runs")
    p.add_argument("--pool", action="store_true", help="pool the runs' episodes (disjoint scenes, same methods)")
    p.add_argument("--identical", action="store_true", help="RUN_A RUN_B: one eval command run twice; do they agree "
                   "episode by episode?")
    p.add_argument("--against", type=Path, nargs="+", metavar="RUN",
                   help="with --pool: another prior's runs on the same scene sets, in the same order")
    p.add_argument("--same-prior", action="store_true", help="with --against: the two sides are refinement variants "
                   "of one prior (e.g. eval --draws): the rule is read on the base policy of the side that has it, for both")
    p.add_argument("--plot", type=Path, metavar="PNG", help="RUNS are pooled summaries (--pool's JSON) of priors on the "
                   "same scenes: draw them side by side per task")
    p.add_argument("--transitions-plot", type=Path, metavar="PNG", help="RUNS is one pooled summary (--pool's JSON): "
                   "draw per task the scenes DemoDiffusion rescued and lost against kinematic retargeting")
    p.add_argument("--spread-plot", type=Path, metavar="PNG", help="RUNS are pooled summaries (--pool's JSON) of "
                   "priors on the same scenes: draw each one's average success per read (base policy, each k, the rule) "
                   "with its 95 %% interval, beside kinematic retargeting's")
    p.add_argument("--spread", action="store_true", help="RUNS are pooled summaries (--pool's JSON) of several "
                   "trainings of one recipe on the same scenes: how far their results spread")
    p.add_argument("--labels", help="with --plot, --spread or --spread-plot: comma-separated names of the priors "
                   "(default: the file names)")
    p.add_argument("--versus", type=Path, nargs="+", metavar="POOLED",
                   help="with --spread: pooled summaries of another recipe's trainings on the same scenes; "
                   "adds the difference of the two recipes' means with a 95 %% t interval over trainings")
    p.add_argument("--versus-labels", help="with --versus: comma-separated names of its trainings "
                   "(default: the file names)")
    p.add_argument("--title", default="", help="with --plot, --spread-plot or --transitions-plot: the figure's title")
    args = p.parse_args()
    if (args.versus or args.versus_labels) and not args.spread:
        p.error("--versus and --versus-labels need --spread")
    if args.versus_labels and not args.versus:
        p.error("--versus-labels needs --versus")
    if args.plot or args.spread or args.spread_plot:
        pooled = labelled(p, "--labels", args.labels, args.runs)
        if args.spread:
            try:
                result = (recipe_difference(pooled, labelled(p, "--versus-labels", args.versus_labels, args.versus))
                          if args.versus else spread(pooled))
                print(json.dumps(result | {"code_version": code_version()}, indent=1))
            except ValueError as exc:
                p.error(str(exc))
            return
        if args.spread_plot:
            from demodiffusion_core.evaluation.eval_plots import plot_spread

            print(plot_spread(pooled, args.spread_plot, title=args.title))
            return
        from demodiffusion_core.evaluation.eval_plots import plot_pooled_priors

        print(plot_pooled_priors(pooled, args.plot, title=args.title))
        return
    if args.transitions_plot:
        from demodiffusion_core.evaluation.eval_plots import plot_transitions

        if len(args.runs) != 1:
            p.error(f"--transitions-plot takes one pooled summary, got {len(args.runs)}")
        print(plot_transitions(json.loads(args.runs[0].read_text()), args.transitions_plot, title=args.title))
        return
    if args.against and not args.pool:
        p.error("--against needs --pool")
    if args.same_prior and not args.against:
        p.error("--same-prior needs --pool ... --against ...")
    if args.pool and args.against:
        try:
            print(json.dumps(compare_pooled(args.runs, args.against, args.same_prior) | {"code_version": code_version()},
                             indent=1))
        except ValueError as exc:
            p.error(str(exc))
        return
    if args.pool:
        try:
            print(json.dumps(pool(args.runs) | {"code_version": code_version()}, indent=1))
        except ValueError as exc:
            p.error(str(exc))
        return
    if len(args.runs) != 2:
        p.error(f"expected RUN_A RUN_B (2 runs), got {len(args.runs)}; --pool takes any number")
    if args.identical:
        print(json.dumps(identical(args.runs[0], args.runs[1]), indent=1))
        return
    print(json.dumps(compare(args.runs[0], args.runs[1]) | {"code_version": code_version()}, indent=1))


if __name__ == "__main__":
    main()
