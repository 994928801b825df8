"""Reading and writing hand trajectories.

Two formats:
- the authors' release: a (T, 21, 3) float `.npy` in the robot base frame, one frame
  per control step (15 Hz in their deploy script); NaN entries mean "not measured";
- our own `.npz`: `keypoints` (T, 21, 3), `valid` (T, 21) bool, `timestamps` (T,),
  `rate_hz` (scalar) and `handedness` ("right" or "left").
"""
from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demodiffusion_core.atomic import save_npz_atomic
from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.npz import open_npz
from demodiffusion_core.types import NUM_KEYPOINTS, HandTrajectory

#: Rate of the release's replay: one keypoint frame per 15 Hz DROID control step.
RELEASE_RATE_HZ = 15.0
NPZ_KEYS = ("keypoints", "valid", "timestamps", "rate_hz", "handedness")


@dataclass(frozen=True)
class LoadReport:
    """What a loader noticed about the file.

    Attributes:
        invalid_keypoints: number of (frame, keypoint) entries read as invalid.
        invalid_frames: indices of frames with at least one invalid keypoint.
    """

    invalid_keypoints: int
    invalid_frames: tuple[int, ...]


def _guess_handedness(path: Path) -> str:
    name = path.name.lower()
    return "left" if "left" in name else "right"


def _read_npy(source: Path | bytes, label: str) -> np.ndarray:
    try:
        if isinstance(source, bytes):
            if not source:
                raise DemoFormatError(f"{label}: empty file, expected a .npy array of shape (T, 21, 3)")
            return np.load(io.BytesIO(source), allow_pickle=False)
        if source.is_dir():
            raise DemoFormatError(f"{label}: is a folder, expected a .npy file")
        if source.stat().st_size == 0:
            raise DemoFormatError(f"{label}: empty file, expected a .npy array of shape (T, 21, 3)")
        return np.load(source, allow_pickle=False)
    except DemoFormatError:
        raise
    except FileNotFoundError as exc:
        raise DemoFormatError(f"{label}: no such file") from exc
    except (ValueError, OSError, EOFError) as exc:
        raise DemoFormatError(f"{label}: not a readable .npy file ({exc}); expected a (T, 21, 3) float array") from exc


def _check_release_array(arr: np.ndarray, label: str) -> np.ndarray:
    if not isinstance(arr, np.ndarray) or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise DemoFormatError(f"{label}: dtype {getattr(arr, 'dtype', type(arr))}, expected a float array")
    if arr.ndim != 3 or arr.shape[1:] != (NUM_KEYPOINTS, 3):
        raise DemoFormatError(f"{label}: shape {arr.shape}, expected (T, {NUM_KEYPOINTS}, 3)")
    if arr.shape[0] == 0:
        raise DemoFormatError(f"{label}: 0 frames, expected at least 1")
    arr = arr.astype(np.float64)
    if np.isinf(arr).any():
        t, j, _ = np.argwhere(np.isinf(arr))[0]
        raise DemoFormatError(f"{label}: infinite value at frame {t} keypoint {j}; expected finite metres or NaN for missing")
    return arr


def _report(traj: HandTrajectory) -> LoadReport:
    invalid = ~traj.valid
    return LoadReport(int(invalid.sum()), tuple(int(i) for i in np.flatnonzero(invalid.any(axis=1))))


def _require_some_valid(traj: HandTrajectory, label: str) -> None:
    if not traj.valid.any():
        raise DemoFormatError(f"{label}: every keypoint is invalid (NaN); expected at least one measured keypoint")


def load_release_npy(
    source: str | os.PathLike | bytes,
    *,
    rate_hz: float = RELEASE_RATE_HZ,
    handedness: str | None = None,
    label: str | None = None,
) -> tuple[HandTrajectory, LoadReport]:
    """Read the authors' release format.

    Args:
        source: a path, or the file's bytes (an upload).
        rate_hz: frame rate to assign (the release replays at 15 Hz).
        handedness: "right"/"left"; guessed from the file name when None.
        label: name used in error messages (defaults to the path).

    Returns:
        The trajectory (NaN entries invalid) and a report of the invalid entries.
    """
    path = None if isinstance(source, bytes) else Path(source)
    label = label or (str(path) if path else "upload")
    arr = _check_release_array(_read_npy(source if path is None else path, label), label)
    hand = handedness or (_guess_handedness(path) if path else "right")
    try:
        traj = HandTrajectory.from_keypoints(arr, rate_hz=rate_hz, handedness=hand)  # type: ignore[arg-type]
    except ValidationError as exc:
        raise DemoFormatError(f"{label}: {exc}") from exc
    _require_some_valid(traj, label)
    return traj, _report(traj)


def save_npz(traj: HandTrajectory, path: str | os.PathLike) -> Path:
    """Write our `.npz` format atomically (temp file, then rename)."""
    return save_npz_atomic(
        path,
        keypoints=traj.keypoints,
        valid=traj.valid,
        timestamps=traj.timestamps,
        rate_hz=np.float64(traj.rate_hz),
        handedness=np.str_(traj.handedness),
        confidence=traj.confidence,
    )


def load_npz(source: str | os.PathLike | bytes, *, label: str | None = None) -> tuple[HandTrajectory, LoadReport]:
    """Read our `.npz` format (a path or the file's bytes)."""
    label = label or ("upload" if isinstance(source, bytes) else str(source))
    with open_npz(source, label, NPZ_KEYS) as data:
        kp = data["keypoints"]
        if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3):
            raise DemoFormatError(f"{label}: keypoints shape {kp.shape}, expected (T, {NUM_KEYPOINTS}, 3)")
        try:
            traj = HandTrajectory(
                keypoints=kp,
                valid=data["valid"],
                timestamps=data["timestamps"],
                rate_hz=float(data["rate_hz"]),
                handedness=str(data["handedness"]),  # type: ignore[arg-type]
                confidence=data["confidence"] if "confidence" in data.files else None,
            )
        except ValidationError as exc:
            raise DemoFormatError(f"{label}: {exc}") from exc
    _require_some_valid(traj, label)
    return traj, _report(traj)


def load_hand_trajectory(
    path: str | os.PathLike, *, rate_hz: float = RELEASE_RATE_HZ
) -> tuple[HandTrajectory, LoadReport]:
    """Load either format, chosen by content (an .npz is a zip archive)."""
    path = Path(path)
    if not path.exists():
        raise DemoFormatError(f"{path}: no such file")
    if path.is_dir():
        raise DemoFormatError(f"{path}: is a folder, expected a .npy or .npz file")
    with path.open("rb") as f:
        head = f.read(4)
    if head.startswith(b"PK"):
        return load_npz(path)
    return load_release_npy(path, rate_hz=rate_hz)
