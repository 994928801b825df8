"""`demodiffusion bench NAME`: benchmarks that print side-by-side figures."""
from __future__ import annotations

import argparse
import importlib

from app.output import emit

#: Each names a module `bench.<name>` with `run(repeats) -> dict` and `describe(dict) -> str`.
BENCHMARKS = ("retarget", "sim", "policy", "refine", "triangulate", "mediapipe", "api", "studio")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark", description="Run a benchmark and print its figures.")
    p.add_argument("name", choices=BENCHMARKS, help="which benchmark")
    p.add_argument("--repeats", type=int, default=5, help="repeats; the best time is kept")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"bench.{args.name}")
    emit(module.run(args.repeats), args.json, module.describe)
    return 0
