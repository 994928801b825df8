"""`demodiffusion process-demo`: multi-view videos of a hand -> a HandTrajectory.

Runs a hand estimator on every view, synchronizes the views by timestamp,
triangulates and filters, and writes into --out:
- hand.npz: the trajectory (our HandTrajectory format, `hand.io.load_npz`);
- keypoints2d.npz: the synchronized per-view detections (what was triangulated; the
  input format of `demodiffusion triangulate`);
- report.json: per-view counts, synchronization, triangulation figures, filtering.

The views are video files (--video NAME=PATH, timestamps from each file, starting
together unless --offset says otherwise) or a recording of `demodiffusion capture
record` (--recording FILE.mcap: true capture times, the attached rig by default).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.output import emit, warn
from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.capture.keypoints2d import save_keypoints2d
from demodiffusion_core.capture.process import ProcessConfig, process_demo
from demodiffusion_core.hand.filtering import HandFilter
from demodiffusion_core.capture.rig import load_rig
from demodiffusion_core.capture.triangulation import TriangulationConfig
from demodiffusion_core.capture.video import MAX_DROP_FRACTION
from demodiffusion_core.errors import DemoDiffusionError, ValidationError
from demodiffusion_core.hand.estimators.base import HandEstimator
from demodiffusion_core.hand.io import save_npz
from demodiffusion_core.hand.plausibility import check_hand

ESTIMATORS = ("mediapipe", "imported")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "process-demo", help="videos of a hand from calibrated cameras -> a hand trajectory",
        description="Estimate the hand in every view (MediaPipe, or 2D keypoints imported from a file), synchronize "
        "the views by timestamp, triangulate into the rig's world frame and filter. Writes DIR/hand.npz, "
        "DIR/keypoints2d.npz and DIR/report.json.",
    )
    p.add_argument("--rig", type=Path, help="the camera rig JSON (default with --recording: the rig attached to it)")
    p.add_argument("--video", action="append", default=[], metavar="NAME=PATH",
                   help="a view: rig camera name = its video file (repeat for every view, at least 2)")
    p.add_argument("--recording", type=Path,
                   help="instead of --video: an MCAP recording of `demodiffusion capture record` (every camera in it)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--estimator", choices=ESTIMATORS, default="mediapipe",
                   help="mediapipe (default, runs offline) or imported (--keypoints2d)")
    p.add_argument("--keypoints2d", type=Path,
                   help="with --estimator imported: a kp2d.npz, or a folder of NAME.npy / NAME.json per camera")
    p.add_argument("--hand", choices=("right", "left"), default="right", help="the demonstrating hand")
    p.add_argument("--mirrored", action="store_true",
                   help="mediapipe: the videos are mirrored selfie images (keeps MediaPipe's handedness labels)")
    p.add_argument("--max-hands", type=int, choices=(1, 2), default=2,
                   help="mediapipe: hands looked for (default 2, so the requested one is picked when both are in "
                   "view; 1 is about 4x faster on video when only one hand is ever visible)")
    p.add_argument("--rate", type=float, help="trajectory rate, Hz (default: from the synchronized timestamps)")
    p.add_argument("--offset", action="append", default=[], metavar="NAME=SECONDS",
                   help="start time of a view's video on the common clock (default 0: started together)")
    p.add_argument("--max-drop", type=float, default=MAX_DROP_FRACTION,
                   help=f"largest share of frames synchronization may leave out (default {MAX_DROP_FRACTION})")
    p.add_argument("--threshold", type=float, default=TriangulationConfig().ransac_threshold_px,
                   help="RANSAC inlier threshold, pixels")
    p.add_argument("--no-filter", action="store_true", help="keep the raw triangulation (no outlier rejection, "
                   "gap filling or smoothing)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _pairs(items: list[str], what: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            raise ValidationError(f"{what} {item!r}: expected NAME=VALUE")
        if name in out:
            raise ValidationError(f"{what} {name!r} given twice, expected each view once")
        out[name] = value
    return out


def _estimator(args: argparse.Namespace) -> HandEstimator:
    if args.estimator == "imported":
        if args.keypoints2d is None:
            raise ValidationError("--estimator imported needs --keypoints2d FILE_OR_FOLDER")
        from demodiffusion_core.hand.estimators.imported import ImportedEstimator

        return ImportedEstimator(args.keypoints2d, handedness=args.hand)
    if args.keypoints2d is not None:
        raise ValidationError("--keypoints2d is only used with --estimator imported")
    from demodiffusion_core.hand.estimators.mediapipe import MediaPipeConfig, MediaPipeEstimator

    return MediaPipeEstimator(MediaPipeConfig(hand=args.hand, mirrored=args.mirrored, max_num_hands=args.max_hands))


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    if bool(args.video) == (args.recording is not None):
        raise ValidationError("give the views either as --video NAME=PATH ... or as --recording FILE.mcap")
    if args.recording is not None:
        from demodiffusion_core.capture.live import read_recording

        recording = read_recording(args.recording)
        if args.rig is None and recording.rig is None:
            raise ValidationError(f"{args.recording}: no rig attached; give --rig")
        rig = load_rig(args.rig) if args.rig is not None else recording.rig
        videos = {name: (lambda view=view: view) for name, view in recording.views.items()}
        if not recording.complete:
            print(f"note: {args.recording} was not closed properly; read to its last complete record", file=sys.stderr)
    else:
        if args.rig is None:
            raise ValidationError("--rig is needed with --video")
        rig = load_rig(args.rig)
        videos = _pairs(args.video, "--video")
    try:
        offsets = {k: float(v) for k, v in _pairs(args.offset, "--offset").items()}
    except ValueError as exc:
        raise ValidationError(f"--offset: {exc}; expected NAME=SECONDS") from exc
    try:
        config = ProcessConfig(
            triangulation=TriangulationConfig(ransac_threshold_px=args.threshold),
            filtering=None if args.no_filter else HandFilter(),
            handedness=args.hand, rate_hz=args.rate, offsets_s=offsets, max_drop_fraction=args.max_drop,
        )
    except DemoDiffusionError as exc:
        raise DemoDiffusionError(f"bad option: {exc}") from exc
    bar = tqdm(total=1000, desc="process-demo", unit="‰", file=sys.stderr, leave=False)

    def progress(fraction: float, message: str) -> None:
        bar.update(max(int(fraction * 1000) - bar.n, 0))
        bar.set_postfix_str(message, refresh=False)

    try:
        with _estimator(args) as estimator:
            traj, report = process_demo(rig, videos, estimator, config, progress)
    finally:
        bar.close()
    out = args.out
    summary = report.to_dict(traj)
    hand_path = save_npz(traj, out / "hand.npz")
    kp_path = save_keypoints2d(report.keypoints2d, out / "keypoints2d.npz")
    text = json.dumps(summary, indent=2).encode()
    report_path = atomic_write(out / "report.json", lambda f: f.write(text))
    warnings = warn(f.message for f in check_hand(traj))
    if args.json:  # the readable output lists them itself
        for note in report.notes:
            print(f"note: {note}", file=sys.stderr)
    result = {
        "frames": summary["frames"], "rate_hz": summary["rate_hz"], "valid_fraction": summary["valid_fraction"],
        "reprojection_error_px": summary["triangulation"]["reprojection_error_px"],
        "views": {v: {"frames": d["frames"], "frames_with_hand": d["frames_with_hand"]} for v, d in summary["views"].items()},
        "notes": summary["notes"], "warnings": warnings, "seconds": summary["seconds"],
        "hand": str(hand_path), "keypoints2d": str(kp_path), "report": str(report_path),
    }
    emit(result, args.json, _human)
    return 0


def _human(r: dict) -> str:
    err = r["reprojection_error_px"]
    lines = [f"frames: {r['frames']} at {r['rate_hz']:.3g} Hz, valid keypoints {r['valid_fraction']:.1%}"]
    if err["median"] is not None:
        lines.append(f"reprojection error: median {err['median']:.2f} px, p95 {err['p95']:.2f} px")
    for v, d in r["views"].items():
        lines.append(f"  {v}: hand in {d['frames_with_hand']} of {d['frames']} frames")
    lines += [f"note: {n}" for n in r["notes"]]
    lines.append(f"wrote {r['hand']}, {r['keypoints2d']}, {r['report']} ({r['seconds']:.1f} s)")
    return "\n".join(lines)
