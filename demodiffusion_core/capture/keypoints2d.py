"""Per-view 2D hand detections: the input of triangulation.

The file format `kp2d.npz` (what `demodiffusion triangulate --keypoints2d` reads):
    cameras     (C,) str, camera names as in the rig
    points      (C, T, 21, 2) float pixels (distorted, as the camera saw them); NaN = not seen
    confidence  (C, T, 21) float in [0, 1]; 0 where not seen
    timestamps  (T,) float seconds, strictly increasing (optional)

A detection counts as seen when both pixel coordinates are finite and its confidence
is above 0. On construction, unseen entries are normalized: their points become NaN
and their confidence 0, so that the two arrays never disagree.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demodiffusion_core.atomic import save_npz_atomic
from demodiffusion_core.checks import as_array, check_timestamps
from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.npz import open_npz
from demodiffusion_core.types import NUM_KEYPOINTS

KP2D_KEYS = ("cameras", "points", "confidence")


@dataclass(frozen=True, eq=False)
class Keypoints2D:
    """2D keypoints of one hand in every camera.

    Attributes:
        cameras: (C,) camera names, unique.
        points: (C, T, 21, 2) float64 pixels; NaN where not seen.
        confidence: (C, T, 21) float64 in [0, 1]; 0 where not seen.
        timestamps: (T,) float64 seconds, strictly increasing, or None.
    """

    cameras: tuple[str, ...]
    points: np.ndarray
    confidence: np.ndarray
    timestamps: np.ndarray | None = None

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams or not all(isinstance(c, str) and c for c in cams):
            raise ValidationError(f"cameras: {list(cams)!r:.80}, expected a non-empty list of camera names")
        dup = sorted({c for c in cams if cams.count(c) > 1})
        if dup:
            raise ValidationError(f"cameras: duplicate names {dup}, expected unique names")
        C = len(cams)
        pts = as_array("points", self.points, (C, None, NUM_KEYPOINTS, 2), finite=False)
        if np.isinf(pts).any():
            c, t, j, _ = np.argwhere(np.isinf(pts))[0]
            raise ValidationError(f"points: infinite value in camera {cams[c]!r} frame {t} keypoint {j}; "
                                  "expected finite pixels or NaN for not seen")
        T = pts.shape[1]
        if T == 0:
            raise ValidationError("points: 0 frames, expected at least 1")
        conf = as_array("confidence", self.confidence, (C, T, NUM_KEYPOINTS), finite=False)
        if np.isnan(conf).any() or np.any((conf < 0) | (conf > 1)):
            raise ValidationError("confidence: values outside [0, 1] (or NaN), expected numbers in [0, 1]")
        seen = np.isfinite(pts).all(axis=-1) & (conf > 0)
        pts, conf = pts.copy(), conf.copy()
        pts[~seen] = np.nan
        conf[~seen] = 0.0
        pts.setflags(write=False)
        conf.setflags(write=False)
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "confidence", conf)
        if self.timestamps is not None:
            ts = as_array("timestamps", self.timestamps, (T,))
            check_timestamps("timestamps", ts)
            object.__setattr__(self, "timestamps", ts)

    @property
    def num_frames(self) -> int:
        return self.points.shape[1]

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    @property
    def seen(self) -> np.ndarray:
        """(C, T, 21) bool: True where the camera reported the keypoint."""
        return self.confidence > 0

    def select(self, cameras: tuple[str, ...] | list[str]) -> "Keypoints2D":
        """The detections of `cameras` only, in that order."""
        missing = [c for c in cameras if c not in self.cameras]
        if missing:
            raise ValidationError(f"cameras {missing} have no detections, expected some of {list(self.cameras)}")
        idx = [self.cameras.index(c) for c in cameras]
        return Keypoints2D(tuple(cameras), self.points[idx], self.confidence[idx], self.timestamps)


def save_keypoints2d(kp: Keypoints2D, path: str | os.PathLike) -> Path:
    """Write `kp` as a kp2d.npz file, atomically."""
    arrays = {"cameras": np.array(kp.cameras, dtype=str), "points": kp.points, "confidence": kp.confidence}
    if kp.timestamps is not None:
        arrays["timestamps"] = kp.timestamps
    return save_npz_atomic(path, **arrays)


def load_keypoints2d(source: str | os.PathLike | bytes, *, label: str | None = None) -> Keypoints2D:
    """Read a kp2d.npz file (a path or the file's bytes), validated.

    Raises:
        DemoFormatError: not an .npz, a key missing, or an array of the wrong shape/type.
    """
    label = label or ("keypoints2d upload" if isinstance(source, (bytes, bytearray)) else str(source))
    with open_npz(source, label, KP2D_KEYS, " [, timestamps]") as data:
        try:
            cameras = data["cameras"]
        except ValueError as exc:  # an object array needs pickle, which we refuse
            raise DemoFormatError(f"{label}: 'cameras' is not a plain string array ({exc})") from exc
        if cameras.ndim != 1 or cameras.dtype.kind not in "US":
            raise DemoFormatError(f"{label}: 'cameras' has shape {cameras.shape} dtype {cameras.dtype}, "
                                  "expected a (C,) array of names")
        names = tuple(str(c) for c in cameras.astype(str))
        points, confidence = data["points"], data["confidence"]
        timestamps = data["timestamps"] if "timestamps" in data.files else None
    for key, arr in (("points", points), ("confidence", confidence)):
        if arr.dtype.kind not in "fiu":
            raise DemoFormatError(f"{label}: '{key}' dtype {arr.dtype}, expected a float array")
    if points.ndim != 4 or points.shape[0] != len(names) or points.shape[2:] != (NUM_KEYPOINTS, 2):
        raise DemoFormatError(f"{label}: 'points' shape {points.shape}, expected ({len(names)}, T, {NUM_KEYPOINTS}, 2) "
                              f"for {len(names)} camera(s)")
    try:
        return Keypoints2D(names, points, confidence, timestamps)
    except ValidationError as exc:
        raise DemoFormatError(f"{label}: {exc}") from exc
