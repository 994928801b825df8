"""Evaluation in simulation, in the shape of the paper's Tables I and IV.

Protocol (identical across methods):
- one synthetic human demo per task, recorded in the task's nominal scene with the
  default human and capture model ("human" seed stream, seed 0; a person doing the task,
  docs/human-model.md), retargeted with the one Panda tool offset
  (`types.PANDA_TOOL_OFFSET`, via `sim.human.retarget_tool_offset`) (with `keypoint_shift_m`, that demo
  shifted in a new random direction for every evaluation episode);
- evaluation episodes place the objects at random within the task's evaluation region
  (spread 1, the paper's taped area) with 2 distractors, from the "eval" seed stream;
  episode e of seed group s uses eval seed `base_seed + 1000 s + e`, the same scene for
  every method;
- every method runs through the one executor (`demodiffusion_core.rollout.execute`).

Success rates are reported per task and method, as the mean and standard deviation
over seed groups (like the paper's simulation table), plus the average over tasks.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from demodiffusion_core.checks import check_count
from demodiffusion_core.demo import RobotDemo, retarget_to_robot
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.evaluation.rule import paper_rule_k
from demodiffusion_core.evaluation.stats import bootstrap_average, bootstrap_difference, wilson_interval
from demodiffusion_core.rollout import ExecutorConfig, execute
from demodiffusion_core.types import RetargetParams


@dataclass(frozen=True)
class EvalConfig:
    """Attributes:
    tasks: task names. methods: subset of kinematic, policy, demodiffusion.
    noise_levels: k values for demodiffusion. episodes: per seed group.
    seeds: number of seed groups. base_seed: first eval seed.
    checkpoint: policy checkpoint path (None: the bundled policy), or the ws:// URL of a
        policy server (`demodiffusion policy serve`; each episode connects to it).
    distractors, spread: evaluation scene randomization (spread 0: the demo's scene).
    workers: processes. open_loop: actions executed per re-plan.
    keypoint_shift_m: the paper's noisy-demonstration test: the whole tracked hand is
        shifted by this distance in a random direction (drawn once per task demo).
    variant: retargeting variant ("all-fingers" or the "thumb-index" ablation).
    ray_address: run the episodes as Ray tasks: "local" (a local Ray of `workers`
        CPUs) or a cluster's address; None: the process pool.
    draws: noise draws averaged per refined chunk for demodiffusion (`refine`; 1, the
        default, is the paper's method).
    """

    tasks: tuple[str, ...]
    methods: tuple[str, ...] = ("kinematic", "policy", "demodiffusion")
    noise_levels: tuple[float, ...] = (0.2, 0.4)
    episodes: int = 10
    seeds: int = 3
    base_seed: int = 0
    checkpoint: str | None = None
    distractors: int = 2
    spread: float = 1.0
    workers: int = 2
    open_loop: int = 8
    keypoint_shift_m: float = 0.0
    variant: str = "all-fingers"
    ray_address: str | None = None
    draws: int = 1

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.seeds < 1:
            raise ValidationError(f"episodes {self.episodes}, seeds {self.seeds}: expected both >= 1")
        for m in self.methods:
            if m not in ("kinematic", "policy", "demodiffusion"):
                raise ValidationError(f"method: {m!r}, expected kinematic, policy or demodiffusion")
        for k in self.noise_levels:
            if not 0 < k < 1:
                raise ValidationError(f"noise level {k}: expected 0 < k < 1 for demodiffusion")
        check_count("draws", self.draws)
        check_count("open_loop", self.open_loop)

    def settings(self) -> list[tuple[str, float]]:
        """(method, k) pairs in table order."""
        out = []
        for m in self.methods:
            if m == "kinematic":
                out.append((m, 0.0))
            elif m == "policy":
                out.append((m, 1.0))
            else:
                out.extend((m, float(k)) for k in self.noise_levels)
        return out


@dataclass(frozen=True, eq=False)
class EvalJob:
    task: str
    method: str
    noise_level: float
    seed_group: int
    eval_seed: int
    demo: RobotDemo
    checkpoint: str | None
    distractors: int
    spread: float
    open_loop: int
    draws: int = 1


@dataclass(frozen=True)
class EpisodeResult:
    task: str
    method: str
    noise_level: float
    seed_group: int
    eval_seed: int
    success: bool
    steps: int
    seconds: float
    error: str = ""


def task_demo(
    task_name: str, *, keypoint_shift_m: float = 0.0, variant: str = "all-fingers", shift_seed: int = 0
) -> RobotDemo:
    """The one demonstration of a task: synthesized, then retargeted to the Panda.

    Args:
        task_name: the task.
        keypoint_shift_m: shift every keypoint by this distance in one random direction
            (the paper's +5 cm noisy-demonstration test); the direction is drawn from
            `shift_seed`, so each evaluation episode gets its own.
        variant: retargeting variant.
        shift_seed: seed of the shift direction.
    """
    from demodiffusion_core.sim.episodes import episode_seed_sequence
    from demodiffusion_core.sim.human import HumanDemoParams, retarget_tool_offset, synthesize_demo
    from demodiffusion_core.sim.tasks import make_task

    params = HumanDemoParams()
    demo_seq = episode_seed_sequence(task_name, 0, "human")
    hand = synthesize_demo(make_task(task_name), params, np.random.default_rng(demo_seq)).hand
    if keypoint_shift_m > 0:
        direction = np.random.default_rng(episode_seed_sequence(task_name, shift_seed, "human").spawn(2)[1]).normal(size=3)
        hand = hand.replace(keypoints=hand.keypoints + keypoint_shift_m * direction / np.linalg.norm(direction))
    return retarget_to_robot(hand, RetargetParams(variant=variant, tool_offset=tuple(retarget_tool_offset(params))))


def run_job(job: EvalJob) -> EpisodeResult:
    """One evaluation episode (a picklable module-level function for worker processes)."""
    from demodiffusion_core.policy.remote import close_policy
    from demodiffusion_core.sim.episodes import episode_layout
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task

    start = time.perf_counter()
    policy = None
    try:
        if job.noise_level > 0:
            from demodiffusion_core.policy.remote import open_policy

            import torch

            torch.set_num_threads(1)  # one process per core
            policy = open_policy(job.checkpoint)  # a checkpoint, or a policy server's ws:// URL
        task = make_task(job.task)
        layout = episode_layout(task, job.eval_seed, stream="eval", spread=job.spread, distractors=job.distractors)
        env = TaskEnv(task, layout)
        try:
            config = ExecutorConfig(method=job.method, noise_level=job.noise_level, seed=job.eval_seed,  # type: ignore[arg-type]
                                    horizon=policy.config.horizon if policy else 10, open_loop=job.open_loop,
                                    draws=job.draws)
            episode = execute(env, job.demo, config, policy)
        finally:
            env.close()
            close_policy(policy)
        return EpisodeResult(job.task, job.method, job.noise_level, job.seed_group, job.eval_seed, episode.success,
                             episode.steps, time.perf_counter() - start)
    except Exception as exc:  # one broken episode must not end the evaluation; it counts as a failure
        return EpisodeResult(job.task, job.method, job.noise_level, job.seed_group, job.eval_seed, False, 0,
                             time.perf_counter() - start, f"{type(exc).__name__}: {exc}")


def lost_job(job: EvalJob, error: BaseException) -> EpisodeResult:
    """The failed result of an episode whose worker died twice (Ray)."""
    return EpisodeResult(job.task, job.method, job.noise_level, job.seed_group, job.eval_seed, False, 0, 0.0,
                         f"worker lost twice: {type(error).__name__}: {error}")


@dataclass(frozen=True)
class EvalReport:
    """Rows: one per (task, method, k) with success mean/std over seed groups."""

    rows: tuple[dict, ...]
    episodes: tuple[EpisodeResult, ...]
    seconds: float
    config: EvalConfig = field(repr=False)

    def rate(self, task: str, method: str, k: float) -> float | None:
        for r in self.rows:
            if r["task"] == task and r["method"] == method and r["noise_level"] == k:
                return r["success_rate"]
        return None

    def paper_rule(self) -> list[dict]:
        """Per task: the paper's choice k = 0.2 where the base policy never succeeds,
        0.4 otherwise, and its success; next to the best evaluated k (an oracle)."""
        levels = sorted({r["noise_level"] for r in self.rows if r["method"] == "demodiffusion"})
        out = []
        for task in self.config.tasks:
            policy = self.rate(task, "policy", 1.0)
            rule_k = paper_rule_k(policy != 0)
            by_k = {k: self.rate(task, "demodiffusion", k) for k in levels}
            best_k = max(by_k, key=lambda k: by_k[k]) if by_k else None
            out.append({"task": task, "policy_success": policy, "rule_k": rule_k, "rule_success": by_k.get(rule_k),
                        "best_k": best_k, "best_success": by_k.get(best_k) if best_k is not None else None})
        return out

    def outcomes(self, method: str, k: float | dict[str, float]) -> dict[str, list[bool]]:
        """task -> episode outcomes in scene order, for one method at k (or a k per task)."""
        out = {}
        for task in self.config.tasks:
            level = k[task] if isinstance(k, dict) else k
            mine = sorted((r for r in self.episodes if r.task == task and r.method == method and r.noise_level == level),
                          key=lambda r: (r.seed_group, r.eval_seed))
            out[task] = [bool(r.success) for r in mine]
        return out

    def averages(self) -> list[dict]:
        """Average success over tasks for each (method, k), with a 95 % bootstrap interval."""
        out = []
        for method, k in self.config.settings():
            rates = [r["success_rate"] for r in self.rows if r["method"] == method and r["noise_level"] == k]
            outcomes = self.outcomes(method, k)
            ci = list(bootstrap_average(outcomes)) if all(outcomes.values()) else None
            out.append({"method": method, "noise_level": k, "success_rate": float(np.mean(rates)) if rates else None,
                        "ci95": ci})
        return out

    def comparison(self) -> dict | None:
        """DemoDiffusion with the paper's k rule against the better baseline (by average),
        paired by scene, with a 95 % bootstrap interval of the difference; None when a
        method or a rule level was not evaluated."""
        rule = {r["task"]: r["rule_k"] for r in self.paper_rule()}
        settings = set(self.config.settings())
        needed = {("kinematic", 0.0), ("policy", 1.0)} | {("demodiffusion", k) for k in rule.values()}
        if not needed <= settings:
            return None
        dd = self.outcomes("demodiffusion", rule)
        baselines = {m: self.outcomes(m, k) for m, k in (("kinematic", 0.0), ("policy", 1.0))}
        averages = {m: float(np.mean([np.mean(v) for v in o.values()])) for m, o in baselines.items()}
        better = max(averages, key=averages.get)
        diff, lo, hi = bootstrap_difference(dd, baselines[better])
        return {"demodiffusion_rule": float(np.mean([np.mean(v) for v in dd.values()])),
                "demodiffusion_rule_ci95": list(bootstrap_average(dd)), "baselines": averages,
                "better_baseline": better, "difference": diff, "difference_ci95": [lo, hi],
                "beats_better_baseline": bool(lo > 0)}


def summarize(results: list[EpisodeResult], config: EvalConfig, seconds: float) -> EvalReport:
    rows = []
    for task in config.tasks:
        for method, k in config.settings():
            mine = [r for r in results if r.task == task and r.method == method and r.noise_level == k]
            per_group = [np.mean([r.success for r in mine if r.seed_group == g]) for g in range(config.seeds)]
            wins = sum(bool(r.success) for r in mine)
            rows.append({
                "task": task, "method": method, "noise_level": k, "episodes": len(mine),
                "success_rate": float(np.mean([r.success for r in mine])),
                "success_std": float(np.std(per_group)), "ci95": list(wilson_interval(wins, len(mine))),
                "errors": sum(bool(r.error) for r in mine),
            })
    return EvalReport(tuple(rows), tuple(results), seconds, config)


def evaluate(config: EvalConfig, progress: bool = True) -> EvalReport:
    """Run the whole evaluation on `config.workers` processes."""
    from demodiffusion_core.sim.episodes import run_many

    start = time.perf_counter()
    seeds = [config.base_seed + 1000 * g + e for g in range(config.seeds) for e in range(config.episodes)]
    demos = {(t, seed): task_demo(t, keypoint_shift_m=config.keypoint_shift_m, variant=config.variant, shift_seed=seed)
             for t in config.tasks for seed in (seeds if config.keypoint_shift_m > 0 else seeds[:1])}

    def demo_for(task: str, seed: int) -> RobotDemo:
        return demos[(task, seed)] if config.keypoint_shift_m > 0 else demos[(task, seeds[0])]

    jobs = [
        EvalJob(task, method, k, g, config.base_seed + 1000 * g + e, demo_for(task, config.base_seed + 1000 * g + e),
                config.checkpoint, config.distractors, config.spread, config.open_loop, config.draws)
        for task in config.tasks
        for g in range(config.seeds)
        for e in range(config.episodes)
        for method, k in config.settings()
    ]
    results = run_many(run_job, jobs, workers=config.workers, progress=progress, description="eval",
                       ray_address=config.ray_address, lost=lost_job)
    return summarize(results, config, time.perf_counter() - start)


def write_report(report: EvalReport, out_dir: str | Path) -> list[Path]:
    """results.json, results.csv (one row per task/method/k) and episodes.csv."""
    import csv
    import io
    import json

    from demodiffusion_core.atomic import atomic_write

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from demodiffusion_core.version import code_version

    payload = {"results": list(report.rows), "averages": report.averages(), "paper_rule": report.paper_rule(),
               "comparison": report.comparison(), "seconds": report.seconds, "code_version": code_version(),
               "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in report.config.__dict__.items()}}
    paths = [atomic_write(out / "results.json", lambda f: f.write(json.dumps(payload, indent=2).encode()))]
    for name, rows in (("results.csv", list(report.rows)), ("episodes.csv", [r.__dict__ for r in report.episodes])):
        if not rows:
            continue
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
        paths.append(atomic_write(out / name, lambda f, text=buf.getvalue(): f.write(text.encode())))
    return paths
