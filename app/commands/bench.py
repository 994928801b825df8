"""`demodiffusion bench NAME`: benchmarks that print side-by-side figures."""
from __future__ import annotations

import argparse

from app.output import emit

BENCHMARKS = ("retarget",)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark", description="Run a benchmark and print its figures.")
    p.add_argument("name", choices=BENCHMARKS, help="which benchmark")
    p.add_argument("--repeats", type=int, default=5, help="repeats; the best time is kept")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench import retarget

    emit(retarget.run(args.repeats), args.json, retarget.describe)
    return 0
