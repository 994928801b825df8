"""`demodiffusion robot check`: connect to a Franka and print what the safety layer
will use: the connection, the model (FR3 or Panda, from the robot's own URDF), the
limits and the current joints."""
from __future__ import annotations

import argparse
import os
import sys

from app.output import emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robot", help="the real robot: check the connection, model, limits and state",
                       description="A real Franka through franky-control (the 'franky' extra).")
    rsub = p.add_subparsers(dest="robot_command", metavar="SUBCOMMAND", required=True)
    check = rsub.add_parser("check", help="connect and print connection, model, limits and q",
                            description="Connect to the robot at --robot-ip (FCI), read its model and limits, "
                            "print them with the current joints; nothing moves. Also says which methods run on "
                            "a real robot (kinematic retargeting and teleop; not the state policy).")
    check.add_argument("--robot-ip", required=True, help="the robot's FCI address (127.0.0.1 for franky-sim)")
    check.add_argument("--realtime", choices=("ignore", "enforce"), default="ignore",
                       help="libfranka's real-time check: ignore (default; no PREEMPT_RT kernel needed) or enforce")
    check.add_argument("--no-gripper", action="store_true", help="the arm has no Franka Hand")
    check.add_argument("--json", action="store_true", help="print one JSON object")
    check.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    from demodiffusion_core.robot.franka import (
        NO_OBJECT_STATE,
        REAL_ROBOT_METHODS,
        FrankaConfig,
        FrankaRobot,
        RobotFaultError,
        franky_available,
    )

    runs = {"methods": list(REAL_ROBOT_METHODS), "teleop": True, "not": ["policy", "demodiffusion"],
            "why": NO_OBJECT_STATE}
    if not franky_available():
        result = {"connection": {"ip": args.robot_ip, "connected": False,
                                 "error": "franky-control is not installed: pip install -e '.[franky]' (make install does)"}}
        emit(result, args.json, _human)
        return 1
    try:
        robot = FrankaRobot(FrankaConfig(args.robot_ip, realtime_ignore=args.realtime == "ignore",
                                         gripper=not args.no_gripper))
    except RobotFaultError as exc:
        emit({"connection": {"ip": args.robot_ip, "connected": False, "error": str(exc)}}, args.json, _human)
        sys.stdout.flush()
        sys.stderr.flush()
        # a connection that timed out leaves libfranka's thread blocked in C++, which aborts at
        # interpreter exit ("terminate called"): leave at once with our own status
        os._exit(1)
    try:
        result = robot.describe() | {"runs": runs}
    finally:
        robot.close()
    emit(result, args.json, _human)
    return 0


def _human(r: dict) -> str:
    c = r["connection"]
    if not c.get("connected"):
        print(f"demodiffusion robot check: {c['error']}", file=sys.stderr)
        return f"not connected to {c['ip']}"
    lim = r["limits"]
    rows = [f"connected to {c['ip']} (realtime {c['realtime']}, gripper {'yes' if c['gripper'] else 'no'}, "
            f"errors {'yes' if c['has_errors'] else 'none'})",
            f"model: {r['model']}   limits from {lim['source']}",
            "joint  q (rad)   lower    upper    vmax    amax"]
    for i in range(7):
        rows.append(f"  {i + 1}   {r['q'][i]:+.4f}  {lim['lower'][i]:+.4f}  {lim['upper'][i]:+.4f}  "
                    f"{lim['velocity'][i]:.3f}  {lim['acceleration'][i]:.1f}")
    rows.append(f"workspace {lim['workspace']['lower']} .. {lim['workspace']['upper']} m, TCP at most "
                f"{lim['max_tcp_speed']} m/s, table at z = {lim['table_z']} m")
    rows.append(f"runs here: {', '.join(r['runs']['methods'])} and teleop; not policy / demodiffusion: {r['runs']['why']}")
    return "\n".join(rows)
