"""The `demodiffusion` command: one subcommand per job.

Every subcommand that computes something takes `--json` and then prints exactly one
JSON object on stdout (progress and messages go to stderr). Bad input exits with
status 2 and a one-line message naming what was wrong.
"""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from demodiffusion_core.errors import DemoDiffusionError

from app.commands import bench, calibrate, capture, evaluate, process_demo, retarget, rollout, sim, studio, train, triangulate
from app.commands import export
from app.commands import robot as robot_command

#: Each module contributes `register(subparsers)`; its parsers set `func`.
COMMANDS = (retarget, sim, train, rollout, evaluate, bench, studio, process_demo, triangulate, calibrate, capture,
            export, robot_command)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="demodiffusion",
        description="DemoDiffusion Studio: one-shot robot imitation of a human demonstration.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except DemoDiffusionError as exc:
        print(f"demodiffusion {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
