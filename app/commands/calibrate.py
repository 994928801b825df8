"""`demodiffusion calibrate ...`: ChArUco boards, camera intrinsics and the camera rig.

    calibrate board --out board.pdf|png       a printable board at true scale
    calibrate intrinsics --images DIR|--video  one camera's K and distortion
    calibrate rig --images DIR --board-pose   every camera's pose in the robot base frame
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from app.output import emit
from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.capture.calibration import (
    CalibrationOptions,
    calibrate_intrinsics,
    calibrate_rig,
    load_image_folder,
    load_rig_folder,
    read_video_frames,
)
from demodiffusion_core.capture.charuco import DICTIONARIES, CharucoBoardSpec, save_board
from demodiffusion_core.capture.rig import save_rig
from demodiffusion_core.errors import DemoFormatError, ValidationError

RIG_LAYOUT = """\
image layout (--images DIR):
  DIR/
    cam_left/  000.png 001.png 002.png ...
    cam_right/ 000.png 001.png 002.png ...
    cam_top/   000.png 001.png 002.png ...
  One subfolder per camera (its name becomes the camera name in the rig). Images with
  the same name (stem) in different folders were taken at the same instant, with the
  board still; every folder must hold the same names. Take 10-30 views, moving and
  tilting the board so that each camera sees it often together with another camera.

board pose (--board-pose): the board's pose in the robot base frame at the reference
  view (--reference-view, default the first name), as a 4x4 matrix T_world_board in
  metres, either 16 numbers (row-major) or a JSON file holding a 4x4 list, 16 numbers,
  or {"T_world_board": [[...]], "view": "000"}. Board frame: origin at the outer corner
  of the chessboard by the first marker (top-left as printed), x along the columns,
  y along the rows, z into the board.
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="ChArUco boards, camera intrinsics and rig extrinsics",
                       description="Camera calibration with a ChArUco board (OpenCV 5): print a board, calibrate "
                       "each camera's intrinsics, then all cameras' poses in the robot base frame.")
    csub = p.add_subparsers(dest="calibrate_command", metavar="SUBCOMMAND", required=True)

    b = csub.add_parser("board", help="write a printable board (PNG or PDF at true scale)",
                        description="Write the board as a PDF page at true physical size (print at 100%%, its "
                        "size and a 50 mm check bar are printed on it) or as a PNG carrying its print resolution.")
    b.add_argument("--out", type=Path, required=True, help="board.pdf or board.png")
    _board_args(b)
    b.add_argument("--dpi", type=float, default=300.0, help="PNG print resolution, dots per inch (default 300)")
    b.add_argument("--margin", type=float, default=0.015, help="white margin around the board, metres (default 0.015)")
    _json_flag(b)
    b.set_defaults(func=run_board)

    i = csub.add_parser("intrinsics", help="one camera's K and distortion from board images or a video",
                        description="Calibrate one camera (pinhole + k1 k2 p1 p2 k3) from images of the board. "
                        "Views with too few corners or a high reprojection error are rejected; the report warns "
                        "about poor coverage of the image and too little tilt.")
    src = i.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", type=Path, help="folder of board images (png, jpg, ...)")
    src.add_argument("--video", type=Path, help="a video of the board (alternative to --images)")
    i.add_argument("--every", type=int, default=10, help="with --video: use every Nth frame (default 10)")
    i.add_argument("--max-frames", type=int, help="with --video: use at most this many sampled frames")
    _board_args(i)
    _option_args(i)
    i.add_argument("--out", type=Path, help="write the result (K, dist, report) as JSON here")
    _json_flag(i)
    i.set_defaults(func=run_intrinsics)

    r = csub.add_parser("rig", help="all cameras' poses in the robot base frame from shared board views",
                        description="Calibrate a multi-camera rig: intrinsics per camera (from --intrinsics files, "
                        "else from these views), board poses per view by PnP chained into one frame, a sparse "
                        "bundle adjustment over all camera and board poses, and world alignment by the board's "
                        "pose in the robot base frame at one view.",
                        epilog=RIG_LAYOUT, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--images", type=Path, required=True, help="folder with one subfolder of images per camera")
    _board_args(r)
    r.add_argument("--board-pose", nargs="+", required=True, metavar="POSE",
                   help="T_world_board at the reference view: a JSON file or 16 numbers (row-major 4x4, metres)")
    r.add_argument("--reference-view", help="image name (stem) whose board pose is --board-pose (default: the "
                   "JSON's 'view', else the first name)")
    r.add_argument("--intrinsics", action="append", default=[], metavar="CAMERA=FILE",
                   help="a camera's intrinsics JSON (with K and dist, e.g. from `calibrate intrinsics --out`); "
                   "repeatable; cameras without one are calibrated from the rig views")
    r.add_argument("--refine-intrinsics", action="store_true", help="also refine the intrinsics in the bundle adjustment")
    _option_args(r)
    r.add_argument("--out", type=Path, required=True, help="write the rig JSON here")
    r.add_argument("--report", type=Path, help="write the full calibration report as JSON here")
    _json_flag(r)
    r.set_defaults(func=run_rig)


def _board_args(p: argparse.ArgumentParser) -> None:
    d = CharucoBoardSpec()
    p.add_argument("--squares", default=f"{d.squares[0]}x{d.squares[1]}",
                   help="chessboard squares COLSxROWS (default %(default)s)")
    p.add_argument("--square-size", type=float, default=d.square_size, help="square side, metres (default %(default)s)")
    p.add_argument("--marker-size", type=float, default=d.marker_size, help="marker side, metres (default %(default)s)")
    p.add_argument("--dictionary", default=d.dictionary, metavar="DICT",
                   help=f"ArUco dictionary (default %(default)s; one of {', '.join(sorted(DICTIONARIES))})")
    p.add_argument("--legacy-pattern", action="store_true", help="boards printed by OpenCV < 4.6 with an even row count")


def _option_args(p: argparse.ArgumentParser) -> None:
    d = CalibrationOptions()
    p.add_argument("--min-corners", type=int, default=d.min_corners, help="fewest corners a view needs (default %(default)s)")
    p.add_argument("--min-views", type=int, default=d.min_views, help="fewest usable views per camera (default %(default)s)")
    p.add_argument("--max-view-error", type=float, default=d.max_view_error_px,
                   help="reject views with a larger RMS reprojection error, pixels (default %(default)s)")
    p.add_argument("--fix-k3", action="store_true", help="estimate k1 k2 p1 p2 only (k3 = 0)")
    p.add_argument("--zero-tangent", action="store_true", help="no tangential distortion (p1 = p2 = 0)")


def _json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _spec(args: argparse.Namespace) -> CharucoBoardSpec:
    try:
        return CharucoBoardSpec.parse(args.squares, args.square_size, args.marker_size, args.dictionary,
                                      args.legacy_pattern)
    except ValidationError as exc:
        raise ValidationError(f"board: {exc}") from exc


def _options(args: argparse.Namespace) -> CalibrationOptions:
    return CalibrationOptions(min_corners=args.min_corners, min_views=args.min_views,
                              max_view_error_px=args.max_view_error, fix_k3=args.fix_k3, zero_tangent=args.zero_tangent)


def _progress_bar(desc: str):
    """A tqdm bar on stderr driven by the core's progress(fraction, message) callback."""
    from tqdm import tqdm

    bar = tqdm(total=1000, desc=desc, file=sys.stderr, leave=False, bar_format="{percentage:3.0f}%|{bar}| {desc}")

    def update(fraction: float, message: str) -> None:
        bar.n = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        bar.set_description_str(f"{desc}: {message}", refresh=False)
        bar.refresh()

    return bar, update


def _write_json(path: Path, data: dict) -> str:
    text = json.dumps(data, indent=2).encode()
    return str(atomic_write(path, lambda f: f.write(text)))


# --------------------------------------------------------------------------- board


def run_board(args: argparse.Namespace) -> int:
    spec = _spec(args)
    printed = save_board(spec, args.out, dpi=args.dpi, margin=args.margin)
    result = printed.to_dict() | {"board": spec.to_dict(), "out": str(printed.path)}
    emit(result, args.json, lambda r: (f"wrote {r['out']}: {spec.describe()}; page "
                                       f"{r['page_size_mm'][0]:.1f} x {r['page_size_mm'][1]:.1f} mm"
                                       + (f", {r['pixels'][0]}x{r['pixels'][1]} px at {r['dpi']:g} dpi" if "pixels" in r else
                                          "; print at 100% (actual size)")))
    return 0


# --------------------------------------------------------------------------- intrinsics


def run_intrinsics(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    spec, options = _spec(args), _options(args)
    if args.images is not None:
        names, images = load_image_folder(args.images)
        source = {"images": str(args.images)}
    else:
        names, images = read_video_frames(args.video, every=args.every, max_frames=args.max_frames)
        source = {"video": str(args.video), "every": args.every}
    bar, progress = _progress_bar("intrinsics")
    try:
        res = calibrate_intrinsics(images, spec, names=names, options=options, progress=progress)
    finally:
        bar.close()
    result = res.to_dict() | {"images": len(images), "source": source, "board": spec.to_dict(),
                              "seconds": time.perf_counter() - start}
    if args.out:
        result["out"] = _write_json(args.out, result)
    emit(result, args.json, _human_intrinsics)
    return 0


def _human_intrinsics(r: dict) -> str:
    K = np.array(r["K"])
    lines = [
        f"views: {r['views_used']} used of {r['images']}, {len(r['views_rejected'])} rejected",
        f"fx {K[0, 0]:.2f}  fy {K[1, 1]:.2f}  cx {K[0, 2]:.2f}  cy {K[1, 2]:.2f} px",
        "dist (k1 k2 p1 p2 k3): " + " ".join(f"{v:.5f}" for v in r["dist"]),
        f"RMS reprojection error: {r['rms_px']:.3f} px; corner coverage {100 * r['coverage']:.0f}% of the image grid",
    ]
    lines += [f"rejected {v['view']}: {v['reason']}" for v in r["views_rejected"][:20]]
    lines += [f"warning: {w}" for w in r["warnings"]]
    if "out" in r:
        lines.append(f"wrote {r['out']}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- rig


def _read_pose_json(path: Path) -> tuple[object, str | None]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DemoFormatError(f"--board-pose {path}: not a readable JSON file ({exc})") from exc
    if isinstance(data, dict):
        if "T_world_board" not in data:
            raise DemoFormatError(f"--board-pose {path}: object without 'T_world_board'")
        view = data.get("view")
        return data["T_world_board"], None if view is None else str(view)
    return data, None


def parse_board_pose(tokens: list[str]) -> tuple[np.ndarray, str | None]:
    """--board-pose tokens -> ((4, 4) T_world_board, reference view named in the JSON or None)."""
    view = None
    if len(tokens) == 1 and Path(tokens[0]).is_file():
        value, view = _read_pose_json(Path(tokens[0]))
    else:
        parts = [t for tok in tokens for t in tok.replace(",", " ").split()]
        try:
            value = [float(t) for t in parts]
        except ValueError:
            raise ValidationError(f"--board-pose {' '.join(tokens)!r}: expected a JSON file or 16 numbers") from None
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else np.zeros(0)
    if arr.size != 16:
        raise ValidationError(f"--board-pose: {arr.size} numbers, expected 16 (a row-major 4x4 T_world_board)")
    return arr.reshape(4, 4), view


def _read_intrinsics(items: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ValidationError(f"--intrinsics {item!r}: expected CAMERA=FILE")
        try:
            data = json.loads(Path(path).read_text())
            out[name] = (np.asarray(data["K"], float), np.asarray(data["dist"], float))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise DemoFormatError(f"--intrinsics {item}: expected a JSON file with 'K' (3x3) and 'dist' ({exc!r})") from exc
    return out


def run_rig(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    spec, options = _spec(args), _options(args)
    T_world_board, pose_view = parse_board_pose(args.board_pose)
    intrinsics = _read_intrinsics(args.intrinsics)
    names, views = load_rig_folder(args.images)
    reference = args.reference_view or pose_view or names[0]
    bar, progress = _progress_bar("rig")
    try:
        rig, report = calibrate_rig(views, spec, intrinsics, T_world_board, view_names=names, reference_view=reference,
                                    refine_intrinsics=args.refine_intrinsics, options=options, progress=progress)
    finally:
        bar.close()
    out = save_rig(rig, args.out)
    full = report.to_dict()
    result = {
        "rms_px": full["rms_px"],
        "initial_rms_px": full["initial_rms_px"],
        "per_camera": full["per_camera"],
        "cameras": list(rig.names),
        "views": len(names),
        "views_used": len(full["views_used"]),
        "views_rejected": full["views_rejected"],
        "warnings": full["warnings"],
        "reference_view": full["reference_view"],
        "out": str(out),
        "seconds": time.perf_counter() - start,
    }
    if args.report:
        result["report"] = _write_json(args.report, full | {"board": spec.to_dict(), "rig": rig.to_dict()})
    emit(result, args.json, _human_rig)
    return 0


def _human_rig(r: dict) -> str:
    lines = [f"cameras: {', '.join(r['cameras'])}; views {r['views_used']} used of {r['views']}; "
             f"reference view {r['reference_view']}",
             f"RMS reprojection error: {r['initial_rms_px']:.3f} px before, {r['rms_px']:.3f} px after adjustment"]
    for name, c in r["per_camera"].items():
        lines.append(f"  {name}: {c['rms_px']:.3f} px over {c['views']} views ({c['corners']} corners), "
                     f"worst view {c['max_view_rms_px']:.3f} px")
    lines += [f"rejected {v['camera']}/{v['view']}: {v['reason']}" for v in r["views_rejected"][:20]]
    lines += [f"warning: {w}" for w in r["warnings"]]
    lines.append(f"wrote {r['out']}")
    return "\n".join(lines)

