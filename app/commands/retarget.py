"""`demodiffusion retarget KEYPOINTS`: hand keypoints to Panda poses, joints and actions."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from app.output import emit, warn
from demodiffusion_core.demo import retarget_to_robot
from demodiffusion_core.errors import DemoDiffusionError
from demodiffusion_core.hand.io import RELEASE_RATE_HZ, load_hand_trajectory
from demodiffusion_core.hand.plausibility import check_hand, check_reach, require_plausible
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.types import SMOOTHINGS, VARIANTS, RetargetParams


def register(sub: argparse._SubParsersAction) -> None:
    defaults = RetargetParams()
    p = sub.add_parser(
        "retarget",
        help="retarget a hand trajectory to the Panda (gripper pose, opening, IK)",
        description="Retarget hand keypoints (the authors' (T,21,3) .npy or our .npz) to Panda TCP poses, "
        "gripper commands and arm joints.",
    )
    p.add_argument("keypoints", type=Path, help="(T, 21, 3) .npy in the robot frame, or our .npz")
    p.add_argument("--variant", choices=VARIANTS, default=defaults.variant,
                   help="all-fingers: thumb vs mean of the other tips (paper); thumb-index: thumb vs index tip")
    p.add_argument("--smoothing", choices=SMOOTHINGS, default=defaults.smoothing,
                   help="keypoint filter: none, ema (the authors', alpha 0.1, lags) or zero-phase (default)")
    p.add_argument("--tool-offset", nargs=3, type=float, metavar=("X", "Y", "Z"), default=list(defaults.tool_offset),
                   help="TCP offset from the wrist in the tool frame, metres (default 0 0 0: the paper's wrist)")
    p.add_argument("--max-width", type=float, default=defaults.max_width, help="gripper maximum width, m (Panda: 0.08)")
    p.add_argument("--close-threshold", type=float, default=defaults.close_threshold,
                   help="closed when the normalized opening is below this (default 0.8)")
    p.add_argument("--outlier-threshold", type=float, default=defaults.outlier_threshold,
                   help="reject keypoints this far (m) from their running median as tracking glitches; 0 disables")
    p.add_argument("--exact-rotation", action="store_true",
                   help="track the retargeted rotation as is, without trying the half-turned (equivalent) gripper")
    p.add_argument("--rate", type=float, default=RELEASE_RATE_HZ, help="frame rate of a .npy input, Hz (default 15)")
    p.add_argument("--out", type=Path, help="write the result .npz here")
    p.add_argument("--plot", type=Path, help="write a PNG summary plot here")
    p.add_argument("--force", action="store_true",
                   help="retarget keypoints that cannot be a hand in metres in the robot frame (wrong unit, metres "
                        "away) instead of refusing them")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    try:
        params = RetargetParams(
            variant=args.variant,
            smoothing=args.smoothing,
            tool_offset=tuple(args.tool_offset),
            max_width=args.max_width,
            close_threshold=args.close_threshold,
            outlier_threshold=args.outlier_threshold,
        )
    except DemoDiffusionError as exc:
        raise DemoDiffusionError(f"bad option: {exc}") from exc
    hand, load_report = load_hand_trajectory(args.keypoints, rate_hz=args.rate)
    if load_report.invalid_keypoints:
        print(f"note: {load_report.invalid_keypoints} invalid keypoint(s) (NaN) in "
              f"{len(load_report.invalid_frames)} frame(s)", file=sys.stderr)
    findings = check_hand(hand)
    if not args.force:
        require_plausible([f for f in findings if f.level == "impossible"], what=str(args.keypoints))
    solver = IKSolver()
    demo = retarget_to_robot(hand, params, solver, use_gripper_symmetry=not args.exact_rotation)
    reach = check_reach(demo.ik.reachable)
    warnings = warn(f.message for f in findings + ((reach,) if reach is not None else ()))
    seconds = time.perf_counter() - start
    result = demo.summary() | {"invalid_keypoints": load_report.invalid_keypoints, "warnings": warnings,
                               "seconds": seconds}
    if args.out:
        result["out"] = str(demo.save(args.out))
    if args.plot:
        from demodiffusion_core.evaluation.retarget_plot import plot_robot_demo

        result["plot"] = str(plot_robot_demo(demo, hand, solver.model.limits, args.plot, title=args.keypoints.name))
    emit(result, args.json, _human)
    return 0


def _human(r: dict) -> str:
    pos, rot = r["ik_position_error_mm"], r["ik_rotation_error_deg"]
    lines = [
        f"frames: {r['frames']} at {r['rate_hz']:g} Hz",
        f"gripper closed: {100 * r['gripper_closed_fraction']:.1f}% of frames",
        f"degenerate frames: {len(r['degenerate_frames'])} {r['degenerate_frames'][:20]}",
        f"unreachable frames: {len(r['unreachable_frames'])} {r['unreachable_frames'][:20]}",
        f"tracking glitches treated as missing (outlier frames): {len(r['outlier_frames'])}",
        f"gripper turned by a half turn about its approach axis (gripper_flipped): {r['gripper_flipped']}",
    ]
    if pos["median"] is not None:
        lines.append(f"IK error over reachable frames: position median {pos['median']:.4f} mm, max {pos['max']:.3f} mm; "
                     f"rotation median {rot['median']:.4f} deg, max {rot['max']:.3f} deg")
    lines.extend(f"warning: {w}" for w in r["warnings"])
    lines.append(f"time: {r['seconds']:.3f} s")
    for key in ("out", "plot"):
        if key in r:
            lines.append(f"wrote {r[key]}")
    return "\n".join(lines)
