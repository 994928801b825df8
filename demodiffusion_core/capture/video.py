"""Reading recorded videos (OpenCV) and synchronizing several views by timestamp.

Timestamps of a frame come from the container (`CAP_PROP_POS_MSEC` after reading it)
when those are strictly increasing, else from frame index / frame rate; which one was
used is reported. A video that cannot be opened or has no decodable frame raises a
`VideoError` naming the file; a video that ends before the frame count in its header
is read to its last good frame and the shortfall reported.

`synchronize` matches the frames of several views by time: the view with the lowest
frame rate (then the most frames) is the reference, and each of its frames is kept
when every other view has a frame within the tolerance (default: half the reference's
frame period) of it. Frames of the other views that are not used (a faster camera's
extra frames, frames beyond the others' end) and reference frames without a partner
are counted per view in the result. The views are rejected with a `SyncError` naming
every view and its counts when more than `max_drop_fraction` of the reference frames
have no partner, or of some view's frames lie outside the common time span, or some
view skipped that share of its frames (gaps in its own timeline longer than its frame
period): views are never silently truncated.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Iterator, Mapping

import cv2
import numpy as np

from demodiffusion_core.errors import DemoDiffusionError, ValidationError

#: Default limit on the share of frames synchronization may leave out.
MAX_DROP_FRACTION = 0.1


class VideoError(DemoDiffusionError):
    """A video file could not be read."""


class SyncError(DemoDiffusionError):
    """Views could not be synchronized by their timestamps."""


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video.

    Attributes:
        path: the file.
        width, height: frame size, pixels.
        fps: frame rate from the header (0 when unknown).
        frame_count: frame count from the header (0 when unknown; may be wrong).
    """

    path: Path
    width: int
    height: int
    fps: float
    frame_count: int


def _open(path: Path) -> cv2.VideoCapture:
    if not path.exists():
        raise VideoError(f"{path}: no such video file")
    if path.is_dir():
        raise VideoError(f"{path}: is a folder, expected a video file")
    if path.stat().st_size == 0:
        raise VideoError(f"{path}: empty file, expected a video (mp4, avi, mkv, ...)")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise VideoError(f"{path}: OpenCV cannot open it as a video (corrupt, or a codec this build lacks)")
    return cap


class VideoReader:
    """One pass over a video's frames, collecting their timestamps.

    Use as a context manager; iterate `frames()` once; then `timestamps()` gives the
    times of the frames read and `notes` what was noticed (truncation, timestamp
    source).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._cap = _open(self.path)
        self.info = VideoInfo(
            path=self.path,
            width=int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            height=int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            fps=max(float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0), 0.0),
            frame_count=max(int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0), 0),
        )
        self._container_ms: list[float] = []
        self._consumed = False
        self.notes: list[str] = []

    def frames(self, *, decode: bool = True) -> Iterator[np.ndarray | None]:
        """Yield each frame as (H, W, 3) uint8 RGB, or None with decode=False (the
        frames are then only stepped over, which is much faster)."""
        if self._consumed:
            raise VideoError(f"{self.path}: frames() can be iterated only once per reader")
        self._consumed = True
        while True:
            if decode:
                ok, bgr = self._cap.read()
            else:
                ok, bgr = self._cap.grab(), None
            if not ok:
                break
            self._container_ms.append(float(self._cap.get(cv2.CAP_PROP_POS_MSEC)))
            yield None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        n = len(self._container_ms)
        if n == 0:
            raise VideoError(f"{self.path}: no frame could be decoded (corrupt or empty video)")
        if self.info.frame_count and n < self.info.frame_count:
            self.notes.append(f"{self.path.name}: read {n} of the {self.info.frame_count} frames its header "
                              "announces (truncated or damaged at the end?)")

    @property
    def frames_read(self) -> int:
        return len(self._container_ms)

    def timestamps(self) -> tuple[np.ndarray, str]:
        """((T,) seconds from the first frame, "container" | "frame_rate") of the frames read."""
        if not self._container_ms:
            raise VideoError(f"{self.path}: no frames read yet (iterate frames() first)")
        ms = np.asarray(self._container_ms)
        if len(ms) == 1 or np.all(np.diff(ms) > 0):
            return (ms - ms[0]) / 1000.0, "container"
        if self.info.fps <= 0:
            raise VideoError(f"{self.path}: its frame times are not increasing and its header has no frame rate; "
                             "cannot time its frames")
        self.notes.append(f"{self.path.name}: container timestamps not increasing; using frame / {self.info.fps:g} fps")
        return np.arange(len(ms)) / self.info.fps, "frame_rate"

    def close(self) -> None:
        self._cap.release()

    def __enter__(self) -> "VideoReader":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def read_video(path: str | os.PathLike, *, max_frames: int | None = None) -> tuple[np.ndarray, np.ndarray, VideoInfo]:
    """A whole (short) video in memory: ((T, H, W, 3) uint8 RGB, (T,) seconds, info)."""
    frames = []
    with VideoReader(path) as reader:
        for frame in reader.frames():
            frames.append(frame)
            if max_frames is not None and len(frames) >= max_frames:
                break
        ts, _ = reader.timestamps()
        return np.stack(frames), ts, reader.info


# --------------------------------------------------------------------------- sync


@dataclass(frozen=True, eq=False)
class SyncResult:
    """Frames of several views matched by time.

    Attributes:
        views: view names, in the order given.
        reference: the view whose frames define the common timeline.
        indices: view -> (T,) int64 index of its frame used at each common frame.
        timestamps: (T,) seconds of the common frames (the reference's, plus its offset).
        tolerance_s: the largest time difference allowed in a match.
        frames: view -> frames it had.
        unused: view -> its frames not used (not matched, or beyond the common span).
        reference_unmatched: reference frames dropped because a view had no frame near.
        max_offset_s: the largest spread (latest minus earliest) of the view times
            within one matched set, seconds.
    """

    views: tuple[str, ...]
    reference: str
    indices: dict[str, np.ndarray]
    timestamps: np.ndarray
    tolerance_s: float
    frames: dict[str, int]
    unused: dict[str, int]
    reference_unmatched: int
    max_offset_s: float

    @property
    def num_frames(self) -> int:
        return len(self.timestamps)

    @property
    def identity(self) -> bool:
        """Every view kept all its frames, frame for frame."""
        return all(self.frames[v] == self.num_frames and not self.unused[v] for v in self.views)

    def summary(self) -> dict:
        return {
            "reference": self.reference,
            "frames": self.num_frames,
            "tolerance_s": self.tolerance_s,
            "max_offset_s": self.max_offset_s,
            "reference_unmatched": self.reference_unmatched,
            "views": {v: {"frames": self.frames[v], "used": self.frames[v] - self.unused[v], "unused": self.unused[v]}
                      for v in self.views},
        }


def _period(ts: np.ndarray) -> float:
    return float(np.median(np.diff(ts))) if len(ts) > 1 else float("inf")


def _skipped(ts: np.ndarray) -> int:
    """Frames missing inside a view's own timeline: gaps of k periods hide k - 1 frames."""
    if len(ts) < 3:
        return 0
    steps = np.rint(np.diff(ts) / _period(ts)).astype(np.int64)
    return int(np.sum(np.maximum(steps - 1, 0)))


def _describe(timestamps: Mapping[str, np.ndarray]) -> str:
    parts = []
    for v, ts in timestamps.items():
        rate = 1 / _period(ts) if len(ts) > 1 else 0.0
        parts.append(f"{v}: {len(ts)} frames, {ts[0]:.3f}-{ts[-1]:.3f} s, {rate:.2f} fps")
    return "; ".join(parts)


def synchronize(
    timestamps: Mapping[str, np.ndarray],
    *,
    tolerance_s: float | None = None,
    max_drop_fraction: float = MAX_DROP_FRACTION,
) -> SyncResult:
    """Match the frames of several views by time (module docstring: the rules).

    Args:
        timestamps: view -> (T_v,) strictly increasing seconds on a common clock.
        tolerance_s: largest time difference of a match; default half the
            reference's median frame period.
        max_drop_fraction: reject when more than this share of the reference's
            frames has no partner, of a view's frames lies outside the common span,
            or of a view's frames is missing from its own timeline.

    Raises:
        SyncError: no common frames, or too many frames left out (message: every
            view's frame count, span and rate, and what would be dropped).
    """
    if not timestamps:
        raise ValidationError("timestamps: no views, expected at least one")
    if not 0 <= max_drop_fraction <= 1:
        raise ValidationError(f"max_drop_fraction: {max_drop_fraction!r}, expected a number in [0, 1]")
    ts = {}
    for v, t in timestamps.items():
        arr = np.asarray(t, dtype=np.float64)
        if arr.ndim != 1 or len(arr) == 0 or not np.all(np.isfinite(arr)):
            raise ValidationError(f"view {v!r}: timestamps shape {arr.shape}, expected (T,) finite seconds with T >= 1")
        if len(arr) > 1 and not np.all(np.diff(arr) > 0):
            raise ValidationError(f"view {v!r}: timestamps not strictly increasing")
        ts[v] = arr
    views = tuple(ts)
    reference = min(views, key=lambda v: (-_period(ts[v]), -len(ts[v])))  # slowest, then most complete
    ref = ts[reference]
    if tolerance_s is None:
        periods = [_period(t) for t in ts.values() if len(t) > 1]
        tolerance_s = 0.5 * (_period(ref) if len(ref) > 1 else (min(periods) if periods else 0.0))
    if not (np.isfinite(tolerance_s) and tolerance_s >= 0):
        raise ValidationError(f"tolerance_s: {tolerance_s!r}, expected seconds >= 0")

    keep = np.ones(len(ref), bool)
    nearest: dict[str, np.ndarray] = {}
    for v in views:
        if v == reference:
            nearest[v] = np.arange(len(ref))
            continue
        t = ts[v]
        j = np.clip(np.searchsorted(t, ref), 1, len(t) - 1) if len(t) > 1 else np.zeros(len(ref), np.int64)
        if len(t) > 1:
            j = np.where(np.abs(t[j - 1] - ref) <= np.abs(t[j] - ref), j - 1, j)
        dist = np.abs(t[j] - ref)
        ok = dist <= tolerance_s
        # one frame of a view serves one reference frame at most: the closest one
        cand = np.flatnonzero(ok)
        order = cand[np.lexsort((dist[cand], j[cand]))]
        first = np.concatenate([[True], j[order][1:] != j[order][:-1]]) if len(order) else np.zeros(0, bool)
        ok[:] = False
        ok[order[first]] = True
        keep &= ok
        nearest[v] = j
    if not keep.any():
        raise SyncError(f"no common frames within {tolerance_s * 1000:.1f} ms across the views ({_describe(ts)}); "
                        "are the videos from the same recording, and do they start together?")
    indices = {v: nearest[v][keep].astype(np.int64) for v in views}
    t0, t1 = ref[keep][0] - tolerance_s, ref[keep][-1] + tolerance_s
    unused = {v: len(ts[v]) - int(keep.sum()) for v in views}
    outside = {v: int(np.sum((ts[v] < t0) | (ts[v] > t1))) for v in views}
    ref_unmatched = int((~keep).sum())
    problems = []
    if ref_unmatched > max_drop_fraction * len(ref):
        problems.append(f"{ref_unmatched} of the {len(ref)} frames of {reference!r} have no frame within "
                        f"{tolerance_s * 1000:.1f} ms in every other view")
    for v in views:
        skipped = _skipped(ts[v])
        if skipped > max_drop_fraction * (len(ts[v]) + skipped):
            problems.append(f"{v!r} skipped {skipped} frames in its own timeline (gaps longer than its frame period)")
        if outside[v] > max_drop_fraction * len(ts[v]):
            problems.append(f"{outside[v]} of the {len(ts[v])} frames of {v!r} lie outside the common span "
                            f"{t0:.3f}-{t1:.3f} s")
    if problems:
        raise SyncError(f"views disagree: {'; '.join(problems)} (more than {max_drop_fraction:.0%} would be dropped). "
                        f"Views: {_describe(ts)}. Trim the videos to the same span, give their start offsets, "
                        "or allow more dropping")
    matched = np.stack([ts[v][indices[v]] for v in views])  # (V, T)
    return SyncResult(
        views=views, reference=reference, indices=indices, timestamps=ref[keep].copy(), tolerance_s=float(tolerance_s),
        frames={v: len(ts[v]) for v in views}, unused=unused, reference_unmatched=ref_unmatched,
        max_offset_s=float(np.max(matched.max(axis=0) - matched.min(axis=0))),
    )
