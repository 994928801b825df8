"""`demodiffusion eval`: success rates of kinematic, policy and DemoDiffusion in simulation."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.output import emit
from demodiffusion_core.errors import ValidationError


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated numbers, e.g. 0.2,0.4") from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate methods on the simulated tasks (the paper's Tables I/IV)",
                       description="Run every method through the one closed-loop executor on each task's "
                       "evaluation scenes and report success per task and method.")
    p.add_argument("--tasks", default="all", help="comma-separated task names, or 'all'")
    p.add_argument("--methods", default="kinematic,policy,demodiffusion", help="comma-separated methods")
    p.add_argument("--noise-levels", type=_floats, default=(0.2, 0.4), help="k values for demodiffusion")
    p.add_argument("--draws", type=int, default=1, help="noise draws averaged per refined chunk (1: the paper's "
                   "DemoDiffusion; more keeps what the draws share and averages out each draw's own noise)")
    p.add_argument("--open-loop", type=int, default=8, help="actions executed per re-plan, for every method (default 8, "
                   "the paper's; 1 re-plans every step, as the authors' release does)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per seed group")
    p.add_argument("--seeds", type=int, default=3, help="number of seed groups")
    p.add_argument("--seed", type=int, default=0, help="base evaluation seed")
    p.add_argument("--checkpoint", type=Path, help="policy checkpoint (default: the bundled policy)")
    p.add_argument("--policy", metavar="ws://HOST:PORT", help="use a remote policy server (`demodiffusion policy serve`) "
                   "instead of a checkpoint, for every method")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS", help="run the episodes as Ray tasks: on a "
                   "local Ray of --workers CPUs, or on the cluster at ADDRESS (e.g. auto, ray://head:10001)")
    p.add_argument("--spread", type=float, default=1.0, help="placement region scale (0: the demo's own scene)")
    p.add_argument("--keypoint-shift", type=float, default=0.0,
                   help="shift the demo's keypoints by this many metres in a random direction (paper: 0.05)")
    p.add_argument("--variant", default="all-fingers", choices=("all-fingers", "thumb-index"), help="retargeting variant")
    p.add_argument("--plot", type=Path, help="write success against k (kinematic at 0, policy at 1) as a PNG")
    p.add_argument("--out", type=Path, help="folder for results.json, results.csv, episodes.csv")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from demodiffusion_core.evaluation.harness import EvalConfig, evaluate, write_report
    from demodiffusion_core.sim.tasks import task_names

    tasks = task_names() if args.tasks == "all" else [t.strip() for t in args.tasks.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in task_names()]
    if unknown:
        raise ValidationError(f"--tasks: unknown {', '.join(unknown)}; expected 'all' or some of {', '.join(task_names())}")
    config = EvalConfig(
        tasks=tuple(tasks), methods=tuple(m.strip() for m in args.methods.split(",") if m.strip()),
        noise_levels=args.noise_levels, episodes=args.episodes, seeds=args.seeds, base_seed=args.seed,
        checkpoint=args.policy or (str(args.checkpoint) if args.checkpoint else None), workers=args.workers,
        spread=args.spread, keypoint_shift_m=args.keypoint_shift, variant=args.variant, ray_address=args.ray,
        draws=args.draws, open_loop=args.open_loop,
    )
    report = evaluate(config)
    result = {"results": list(report.rows), "averages": report.averages(), "seconds": report.seconds}
    if "policy" in config.methods and "demodiffusion" in config.methods:
        result["paper_rule"] = report.paper_rule()
        result["comparison"] = report.comparison()
    if args.plot:
        from demodiffusion_core.evaluation.eval_plots import plot_success_vs_noise

        result["plot"] = str(plot_success_vs_noise(list(report.rows), args.plot))
    if args.out:
        result["files"] = [str(p) for p in write_report(report, args.out)]
    emit(result, args.json, _table)
    return 0


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.0f}%"


def _table(r: dict) -> str:
    lines = [f"{'task':18s} {'method':14s} {'k':>4s} {'success':>8s} {'std':>6s} {'n':>4s}"]
    for row in r["results"]:
        lo, hi = row.get("ci95", (0.0, 0.0))
        lines.append(f"{row['task']:18s} {row['method']:14s} {row['noise_level']:4.2f} "
                     f"{100 * row['success_rate']:7.1f}% {100 * row['success_std']:5.1f} {row['episodes']:4d}"
                     f"  95% [{100 * lo:3.0f}, {100 * hi:3.0f}]")
    for avg in r["averages"]:
        lines.append(f"{'average':18s} {avg['method']:14s} {avg['noise_level']:4.2f} {100 * (avg['success_rate'] or 0):7.1f}%")
    for rule in r.get("paper_rule", []):
        lines.append(f"paper's rule {rule['task']:18s} k={rule['rule_k']}: {_pct(rule['rule_success'])}  "
                     f"(best k={rule['best_k']}: {_pct(rule['best_success'])})")
    c = r.get("comparison")
    if c:
        lo, hi = c["difference_ci95"]
        lines.append(f"DemoDiffusion (paper's k rule) {_pct(c['demodiffusion_rule'])} against the better baseline "
                     f"({c['better_baseline']}, {_pct(c['baselines'][c['better_baseline']])}): "
                     f"{100 * c['difference']:+.1f} points, 95 % interval [{100 * lo:+.1f}, {100 * hi:+.1f}]")
    lines.append(f"time: {r['seconds']:.1f} s")
    return "\n".join(lines)
