"""`demodiffusion triangulate`: per-view 2D keypoints + a calibrated rig -> a HandTrajectory.

Reads the rig JSON and a kp2d.npz (`capture.keypoints2d`), triangulates every keypoint
robustly (`capture.triangulation`), filters in time unless --no-filter (the same
filter as process-demo: outlier rejection, gap filling, zero-phase smoothing), and
writes our HandTrajectory .npz (`hand.io.save_npz`).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from app.output import emit, warn
from demodiffusion_core.capture.keypoints2d import load_keypoints2d
from demodiffusion_core.hand.filtering import HandFilter
from demodiffusion_core.capture.rig import load_rig
from demodiffusion_core.capture.triangulation import TriangulationConfig, to_hand_trajectory, triangulate
from demodiffusion_core.errors import DemoDiffusionError
from demodiffusion_core.hand.io import RELEASE_RATE_HZ, save_npz
from demodiffusion_core.hand.plausibility import check_hand
from demodiffusion_core.types import SMOOTHINGS


def register(sub: argparse._SubParsersAction) -> None:
    tri, filt = TriangulationConfig(), HandFilter()
    p = sub.add_parser(
        "triangulate", help="triangulate per-view 2D hand keypoints into a hand trajectory",
        description="Triangulate 2D hand keypoints seen by calibrated cameras (kp2d.npz: cameras, points, "
        "confidence [, timestamps]) into 21 keypoints per frame in the rig's world frame: RANSAC over view pairs, "
        "confidence-weighted DLT, nonlinear refinement. Keypoints that cannot be triangulated stay invalid (NaN).",
    )
    p.add_argument("--rig", type=Path, required=True, help="the camera rig JSON")
    p.add_argument("--keypoints2d", type=Path, required=True,
                   help="kp2d.npz; its camera names must be in the rig (the rig may have more)")
    p.add_argument("--out", type=Path, required=True, help="write the HandTrajectory .npz here")
    p.add_argument("--rate", type=float,
                   help=f"frame rate, Hz (default: from the file's timestamps, else {RELEASE_RATE_HZ:g})")
    p.add_argument("--no-filter", action="store_true",
                   help="write the raw triangulation (no outlier rejection, gap filling or smoothing)")
    p.add_argument("--hand", choices=("right", "left"), default="right", help="handedness of the hand")
    p.add_argument("--threshold", type=float, default=tri.ransac_threshold_px,
                   help=f"RANSAC inlier threshold, pixels (default {tri.ransac_threshold_px:g})")
    p.add_argument("--min-views", type=int, default=tri.min_views,
                   help=f"fewest inlier views of a valid keypoint (default {tri.min_views})")
    p.add_argument("--smoothing", choices=SMOOTHINGS, default=filt.smoothing,
                   help=f"temporal filter when filtering (default {filt.smoothing})")
    p.add_argument("--max-gap", type=float, default=filt.max_gap_s,
                   help=f"interpolate invalid runs up to this long, seconds (default {filt.max_gap_s:g})")
    p.add_argument("--outlier-threshold", type=float, default=filt.outlier_threshold_m,
                   help=f"reject keypoints this far (m) from their running median (default {filt.outlier_threshold_m:g}; "
                   "0 disables)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _rate(args: argparse.Namespace, timestamps: np.ndarray | None) -> float:
    if args.rate is not None:
        if not (np.isfinite(args.rate) and args.rate > 0):
            raise DemoDiffusionError(f"--rate {args.rate}: expected a frame rate in Hz > 0")
        return float(args.rate)
    if timestamps is not None and len(timestamps) > 1:
        return float(1.0 / np.median(np.diff(timestamps)))
    return RELEASE_RATE_HZ


def run(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    try:
        config = TriangulationConfig(min_views=args.min_views, ransac_threshold_px=args.threshold)
        hand_filter = None if args.no_filter else HandFilter(
            outlier_threshold_m=args.outlier_threshold, max_gap_s=args.max_gap, smoothing=args.smoothing)
    except DemoDiffusionError as exc:
        raise DemoDiffusionError(f"bad option: {exc}") from exc
    rig = load_rig(args.rig)
    kp = load_keypoints2d(args.keypoints2d)
    missing = [c for c in kp.cameras if c not in rig.names]
    if missing:
        raise DemoDiffusionError(f"{args.keypoints2d}: cameras {missing} are not in the rig {args.rig} "
                                 f"(it has {list(rig.names)}); expected every kp2d camera to be calibrated")
    rate = _rate(args, kp.timestamps)

    from tqdm import tqdm

    with tqdm(total=kp.num_frames * 21, desc="triangulate", unit="pt", file=sys.stderr, leave=False,
              disable=None) as bar:
        tri = triangulate(rig, kp, config, progress=lambda done, total: bar.update(done - bar.n))
    traj = to_hand_trajectory(tri, rate_hz=rate, timestamps=kp.timestamps, handedness=args.hand)
    filtering = None
    if hand_filter is not None:
        traj, filtering = hand_filter.apply(traj)
    out = save_npz(traj, args.out)
    warnings = warn(f.message for f in check_hand(traj))
    summary = tri.summary()
    result = {
        "frames": summary["frames"],
        "rate_hz": rate,
        "cameras": list(kp.cameras),
        "valid_fraction": summary["valid_fraction"],
        "reprojection_error_px": summary["reprojection_error_px"],
        "inlier_views_mean": summary["inlier_views_mean"],
        "per_camera": summary["per_camera"],
        "filtered": filtering is not None,
        "filtering": filtering,
        "output_valid_fraction": float(traj.valid.mean()),
        "out": str(out),
        "warnings": warnings,
        "seconds": time.perf_counter() - start,
    }
    emit(result, args.json, _human)
    return 0


def _human(r: dict) -> str:
    err = r["reprojection_error_px"]
    lines = [f"frames: {r['frames']} at {r['rate_hz']:g} Hz from {len(r['cameras'])} cameras",
             f"valid keypoints: {100 * r['valid_fraction']:.1f}% triangulated"
             + (f", {100 * r['output_valid_fraction']:.1f}% after filtering" if r["filtered"] else " (not filtered)")]
    if err["median"] is not None:
        lines.append(f"reprojection error: median {err['median']:.2f} px, p95 {err['p95']:.2f} px")
    for name, c in r["per_camera"].items():
        inl = "-" if c["inlier_fraction"] is None else f"{100 * c['inlier_fraction']:.1f}%"
        lines.append(f"  {name}: saw {100 * c['seen_fraction']:.1f}% of the keypoints, inliers {inl}")
    lines.append(f"wrote {r['out']} in {r['seconds']:.2f} s")
    return "\n".join(lines)
