"""2D hand keypoints computed elsewhere (HaMeR, WiLoR, a lab's own detector), from a file.

Accepted layouts (`load_imported`):
1. our `kp2d.npz` (`demodiffusion_core.capture.keypoints2d`): `cameras` (C,),
   `points` (C, T, 21, 2) pixels with NaN = not seen, `confidence` (C, T, 21); every
   view has the same T frames.
2. a folder with one file per camera, named after the camera in the rig, views may
   have different frame counts (each matches its own video):
   - `NAME.npy`: (T, 21, 2) pixels, or (T, 21, 3) pixels plus confidence in [0, 1];
     NaN = not seen (a frame without a hand is a NaN row); with (T, 21, 2) every seen
     keypoint gets confidence 1;
   - `NAME.json`: {"points": T lists of 21 [x, y] pairs (a frame without a hand may
     be null, a keypoint not seen null), "confidence": T lists of 21 numbers
     (optional, default 1 where seen), "handedness": "right" or "left" (optional)}.

Pixels follow OpenCV: x right, y down, as the camera saw them (distorted). Keypoint
order is MediaPipe's / the release's (0 wrist, 1-4 thumb, ..., 17-20 pinky).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from demodiffusion_core.capture.keypoints2d import Keypoints2D, load_keypoints2d
from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.hand.estimators.base import PerViewKeypointsEstimator, ViewKeypoints, check_handedness
from demodiffusion_core.types import NUM_KEYPOINTS


def views_from_keypoints2d(kp: Keypoints2D, handedness: str = "right") -> dict[str, ViewKeypoints]:
    """Split a `Keypoints2D` into one `ViewKeypoints` per camera (hand = `handedness`)."""
    check_handedness("handedness", handedness)
    out = {}
    for c, name in enumerate(kp.cameras):
        detected = np.isfinite(kp.points[c]).all(axis=-1).any(axis=-1)
        out[name] = ViewKeypoints(kp.points[c], kp.confidence[c], tuple(handedness if d else None for d in detected))
    return out


def _view(points: np.ndarray, confidence: np.ndarray | None, handedness: str, label: str) -> ViewKeypoints:
    if points.ndim != 3 or points.shape[1:] != (NUM_KEYPOINTS, 2) or len(points) == 0:
        raise DemoFormatError(f"{label}: points shape {points.shape}, expected (T, {NUM_KEYPOINTS}, 2) with T >= 1")
    seen = np.isfinite(points).all(axis=-1)
    conf = seen.astype(np.float64) if confidence is None else np.where(seen, confidence, 0.0)
    detected = seen.any(axis=-1)
    try:
        return ViewKeypoints(points, conf, tuple(handedness if d else None for d in detected))
    except ValidationError as exc:
        raise DemoFormatError(f"{label}: {exc}") from exc


def _read_npy(path: Path, handedness: str) -> ViewKeypoints:
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise DemoFormatError(f"{path}: not a readable .npy file ({exc}); expected (T, 21, 2) or (T, 21, 3)") from exc
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise DemoFormatError(f"{path}: expected a float array of shape (T, 21, 2) or (T, 21, 3)")
    if arr.ndim != 3 or arr.shape[1] != NUM_KEYPOINTS or arr.shape[2] not in (2, 3):
        raise DemoFormatError(f"{path}: shape {arr.shape}, expected (T, {NUM_KEYPOINTS}, 2) or (T, {NUM_KEYPOINTS}, 3)")
    arr = arr.astype(np.float64)
    conf = None
    if arr.shape[2] == 3:
        conf = np.nan_to_num(arr[..., 2], nan=0.0)
    return _view(arr[..., :2], conf, handedness, str(path))


def _pair(p: object) -> list[float]:
    """[x, y] as floats; None or [null, null] = not seen."""
    if p is None or (isinstance(p, list) and len(p) == 2 and p[0] is None and p[1] is None):
        return [np.nan, np.nan]
    if not isinstance(p, list) or len(p) != 2:
        raise ValueError(f"{p!r:.40} is not an [x, y] pair")
    return [float(p[0]), float(p[1])]


def _read_json(path: Path, handedness: str) -> ViewKeypoints:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, OSError) as exc:
        raise DemoFormatError(f"{path}: not readable JSON ({exc})") from exc
    if not isinstance(data, dict) or not isinstance(data.get("points"), list):
        raise DemoFormatError(f"{path}: expected an object with 'points' (T lists of 21 [x, y])")
    hand = data.get("handedness", handedness)
    if hand not in ("right", "left"):
        raise DemoFormatError(f"{path}: handedness {hand!r}, expected 'right' or 'left'")
    rows = []
    for t, frame in enumerate(data["points"]):
        if frame is None:
            rows.append(np.full((NUM_KEYPOINTS, 2), np.nan))
            continue
        if not isinstance(frame, list) or len(frame) != NUM_KEYPOINTS:
            raise DemoFormatError(f"{path}: points[{t}] is not a list of {NUM_KEYPOINTS} [x, y] (or null)")
        try:
            rows.append(np.array([_pair(p) for p in frame]))
        except (TypeError, ValueError, IndexError) as exc:
            raise DemoFormatError(f"{path}: points[{t}]: {exc}; expected [x, y] pairs or null") from exc
    points = np.array(rows).reshape(len(rows), NUM_KEYPOINTS, 2)
    conf = None
    if data.get("confidence") is not None:
        try:
            conf = np.array([[np.nan if c is None else float(c) for c in row] for row in data["confidence"]])
        except (TypeError, ValueError) as exc:
            raise DemoFormatError(f"{path}: confidence: {exc}; expected T lists of {NUM_KEYPOINTS} numbers") from exc
        if conf.shape != points.shape[:2]:
            raise DemoFormatError(f"{path}: confidence shape {conf.shape}, expected {points.shape[:2]} like points")
        conf = np.nan_to_num(conf, nan=0.0)
    return _view(points, conf, hand, str(path))


def load_imported_views(source: str | os.PathLike, *, handedness: str = "right") -> dict[str, ViewKeypoints]:
    """Read imported 2D keypoints: a kp2d.npz file or a folder of NAME.npy / NAME.json."""
    path = Path(source)
    check_handedness("handedness", handedness)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix in (".npy", ".json") and p.is_file())
        if not files:
            raise DemoFormatError(f"{path}: no NAME.npy or NAME.json files, expected one per camera")
        names = [p.stem for p in files]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise DemoFormatError(f"{path}: both .npy and .json for camera(s) {dup}, expected one file per camera")
        return {p.stem: (_read_npy if p.suffix == ".npy" else _read_json)(p, handedness) for p in files}
    if not path.exists():
        raise DemoFormatError(f"{path}: no such keypoints file or folder")
    return views_from_keypoints2d(load_keypoints2d(path), handedness)


class ImportedEstimator(PerViewKeypointsEstimator):
    """Keypoints read from a file (see the module docstring for the layouts)."""

    name = "imported"

    def __init__(self, source: str | os.PathLike, *, handedness: str = "right") -> None:
        super().__init__(load_imported_views(source, handedness=handedness), str(source))
