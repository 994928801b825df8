"""`demodiffusion bench NAME`: benchmarks that print side-by-side figures."""
from __future__ import annotations

import argparse
import importlib
import inspect
from pathlib import Path

from app.output import emit
from demodiffusion_core.errors import ValidationError

#: Each names a module `bench.<name>` with `run(repeats, **options) -> dict` and `describe(dict) -> str`.
BENCHMARKS = ("retarget", "sim", "policy", "refine", "triangulate", "mediapipe", "api", "studio", "fidelity", "teleop", "levers",
              "remote_policy")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark", description="Run a benchmark and print its figures.")
    p.add_argument("name", choices=BENCHMARKS, help="which benchmark")
    p.add_argument("--repeats", type=int, default=5, help="repeats; the best time is kept")
    p.add_argument("--data", type=Path, help="fidelity: a dataset folder of expert episodes (default: held-out scenes)")
    p.add_argument("--checkpoint", type=Path, help="fidelity: the policy checkpoint (default: the bundled policy)")
    p.add_argument("--variants", help="levers: comma-separated variant names (default: all)")
    p.add_argument("--draws", type=int, help="fidelity: noise draws averaged per refined chunk (default 1, the paper's)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"bench.{args.name}")
    accepted = inspect.signature(module.run).parameters
    options = {k: v for k, v in (("data", args.data), ("checkpoint", args.checkpoint),
                                                ("variants", args.variants), ("draws", args.draws)) if v is not None}
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise ValidationError(f"bench {args.name} takes no --{', --'.join(unknown)}")
    emit(module.run(args.repeats, **options), args.json, module.describe)
    return 0
