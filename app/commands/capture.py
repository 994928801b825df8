"""`demodiffusion capture list|record`: the cameras present, and multi-camera MCAP recording."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.output import emit
from demodiffusion_core.capture.live import (
    MAX_PROBE_INDEX,
    list_cameras,
    no_cameras_message,
    open_sources,
    record,
)
from demodiffusion_core.capture.rig import load_rig
from demodiffusion_core.errors import ValidationError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("capture", help="live cameras: list them, record them to MCAP",
                       description="List the cameras present (OpenCV devices, RealSense when pyrealsense2 is "
                       "installed) and record several at once, timestamped and synchronized, to an MCAP file "
                       "(foxglove.CompressedImage per camera, the rig attached).")
    csub = p.add_subparsers(dest="capture_command", metavar="SUBCOMMAND", required=True)

    ls = csub.add_parser("list", help="list the cameras present", description="Probe OpenCV devices 0..N-1 and "
                         "RealSense devices; print what delivers frames.")
    ls.add_argument("--max-index", type=int, default=MAX_PROBE_INDEX, help="OpenCV indices probed (default 10)")
    ls.add_argument("--json", action="store_true", help="print one JSON object")
    ls.set_defaults(func=run_list)

    rec = csub.add_parser("record", help="record the rig's cameras to MCAP",
                          description="Open one camera per rig camera (by --camera NAME=ID, by the rig's serials "
                          "for RealSense, else in the order found), record for --seconds and write FILE.mcap.")
    rec.add_argument("--rig", type=Path, required=True, help="the camera rig JSON (attached to the recording)")
    rec.add_argument("--out", type=Path, required=True, help="the .mcap file to write")
    rec.add_argument("--seconds", type=float, required=True, help="how long to record")
    rec.add_argument("--camera", action="append", default=[], metavar="NAME=ID",
                     help="rig camera NAME is OpenCV index or RealSense serial ID (repeat)")
    rec.add_argument("--fps", type=float, help="requested frame rate")
    rec.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality 1-100 (default 90)")
    rec.add_argument("--max-index", type=int, default=MAX_PROBE_INDEX, help="OpenCV indices probed (default 10)")
    rec.add_argument("--overwrite", action="store_true", help="replace an existing file")
    rec.add_argument("--json", action="store_true", help="print one JSON object")
    rec.set_defaults(func=run_record)


def run_list(args: argparse.Namespace) -> int:
    cams = list_cameras(args.max_index)
    result = {"cameras": [c.to_dict() for c in cams], "probed": f"/dev/video0..{args.max_index - 1}"}
    if not cams:
        result["message"] = no_cameras_message(args.max_index)
    emit(result, args.json, _human_list)
    return 0


def _human_list(r: dict) -> str:
    if not r["cameras"]:
        return r["message"]
    return "\n".join(f"{c['kind']:9s} {c['id']:>16s}  {c['label']}  {c['width']}x{c['height']}" for c in r["cameras"])


def run_record(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    assignment = {}
    for item in args.camera:
        name, sep, ident = item.partition("=")
        if not sep or not name or not ident:
            raise ValidationError(f"--camera {item!r}: expected NAME=ID (an OpenCV index or a RealSense serial)")
        assignment[name] = ident
    if args.out.exists() and not args.overwrite:
        raise ValidationError(f"{args.out}: already exists; expected a new file (or --overwrite)")
    rig = load_rig(args.rig)
    sources = open_sources(rig, assignment, max_index=args.max_index, fps=args.fps)
    bar = tqdm(total=1000, desc="capture", unit="‰", file=sys.stderr, leave=False)

    def progress(fraction: float, message: str) -> None:
        bar.update(max(int(fraction * 1000) - bar.n, 0))
        bar.set_postfix_str(message, refresh=False)

    try:
        report = record(sources, args.out, args.seconds, rig=rig, jpeg_quality=args.jpeg_quality,
                        overwrite=args.overwrite, progress=progress)
    finally:
        bar.close()
        for s in sources:
            s.close()
    emit(report.to_dict(), args.json, _human_record)
    return 0


def _human_record(r: dict) -> str:
    lines = [f"recorded {r['seconds']:.1f} s to {r['path']}"]
    for name, c in r["cameras"].items():
        lines.append(f"  {name}: {c['frames']} frames at {c['fps']:.1f} fps ({c['width']}x{c['height']})")
    lines.append(f"synchronized frame sets: {r['synced_frames']}" if r["sync"] else f"not synchronized: {r['sync_error']}")
    lines += [f"note: {n}" for n in r["notes"]]
    return "\n".join(lines)

