"""A demonstration from recorded videos: per-view hand estimation, sync, triangulation, filtering.

`process_demo(rig, {view: video}, estimator)`:
1. opens every video first (a corrupt or unreadable one fails before any work) and
   checks that each view is a rig camera whose image size matches its video;
2. runs the estimator over each view's frames (`HandEstimator.estimate_video`),
   collecting each frame's timestamp (`capture.video.VideoReader`);
3. synchronizes the views by timestamp (`capture.video.synchronize`: matched within
   half a frame period, or rejected with an error naming each view's counts);
4. triangulates the synchronized detections (`capture.triangulation.triangulate`);
5. filters the trajectory with `hand.filtering` (outlier rejection against the running
   median, short gaps interpolated, zero-phase low-pass), unless told not to.

Progress is reported as `progress(fraction in [0, 1], message)`, for a backend job.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Union

import numpy as np

from demodiffusion_core.capture.keypoints2d import Keypoints2D
from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.capture.triangulation import (
    Triangulation,
    TriangulationConfig,
    to_hand_trajectory,
    triangulate,
)
from demodiffusion_core.capture.video import MAX_DROP_FRACTION, SyncResult, VideoReader, synchronize
from demodiffusion_core.checks import check_positive
from demodiffusion_core.errors import DemoDiffusionError, ValidationError
from demodiffusion_core.hand.estimators.base import HandEstimator, ViewKeypoints, check_handedness
from demodiffusion_core.hand.filtering import HandFilter
from demodiffusion_core.types import HandTrajectory

#: Called as progress(fraction done in [0, 1], what is happening).
JobProgress = Callable[[float, str], None]
#: A view given as a video file, or as a function that opens a reader with
#: `VideoReader`'s interface (a recorded camera: `capture.live.RecordedView`).
ViewSource = Union[str, os.PathLike, Callable[[], VideoReader]]

#: Share of the progress bar given to hand estimation (decoding and detection).
_ESTIMATION_SHARE = 0.85


@dataclass(frozen=True)
class ProcessConfig:
    """How a demo is processed.

    Attributes:
        triangulation: thresholds of the triangulation.
        filtering: the temporal filter; None keeps the raw triangulation.
        handedness: the demonstrating hand.
        rate_hz: nominal rate of the trajectory; default from the synchronized
            timestamps (median frame period).
        offsets_s: view -> start time of its video on the common clock, seconds
            (default 0: the videos started together).
        tolerance_s: largest time difference of a synchronized match; default half
            the slowest view's frame period.
        max_drop_fraction: synchronization may leave out at most this share of
            frames before the views are rejected.
    """

    triangulation: TriangulationConfig = TriangulationConfig()
    filtering: HandFilter | None = HandFilter()
    handedness: str = "right"
    rate_hz: float | None = None
    offsets_s: Mapping[str, float] = field(default_factory=dict)
    tolerance_s: float | None = None
    max_drop_fraction: float = MAX_DROP_FRACTION

    def __post_init__(self) -> None:
        check_handedness("handedness", self.handedness)
        if self.rate_hz is not None:
            check_positive("rate_hz", self.rate_hz)
        for v, off in self.offsets_s.items():
            if not np.isfinite(off):
                raise ValidationError(f"offset of view {v!r}: {off!r}, expected finite seconds")


@dataclass(frozen=True, eq=False)
class ProcessReport:
    """What `process_demo` did.

    Attributes:
        views: view -> {video, width, height, fps, frames, timestamp_source, hand
            detection counts}.
        sync: the synchronization.
        keypoints2d: the synchronized per-view detections (what was triangulated).
        triangulation: the raw triangulation.
        filtering: what the filter changed (None when not filtered).
        rate_hz: the trajectory's nominal rate.
        estimator: the estimator's name.
        notes: things worth a person's attention (truncated videos, dropped frames,
            handedness disagreements).
        seconds: wall time.
    """

    views: dict[str, dict]
    sync: SyncResult
    keypoints2d: Keypoints2D
    triangulation: Triangulation
    filtering: dict | None
    rate_hz: float
    estimator: str
    notes: tuple[str, ...]
    seconds: float

    def to_dict(self, traj: HandTrajectory | None = None) -> dict:
        """JSON-ready report (with the final trajectory's figures when given)."""
        out = {
            "estimator": self.estimator,
            "frames": self.sync.num_frames,
            "rate_hz": self.rate_hz,
            "views": self.views,
            "sync": self.sync.summary(),
            "triangulation": self.triangulation.summary(),
            "filtering": self.filtering,
            "notes": list(self.notes),
            "seconds": self.seconds,
        }
        if traj is not None:
            out["valid_fraction"] = float(traj.valid.mean())
            out["duration_s"] = float(traj.timestamps[-1] - traj.timestamps[0])
        return out


def _open_view(source: ViewSource) -> VideoReader:
    return source() if callable(source) else VideoReader(source)


def _check_views(rig: CameraRig, videos: Mapping[str, ViewSource]) -> None:
    if len(videos) < 2:
        raise ValidationError(f"{len(videos)} video(s) given ({', '.join(videos) or 'none'}); "
                              "expected at least 2 views to triangulate")
    unknown = [v for v in videos if v not in rig.names]
    if unknown:
        raise ValidationError(f"video view(s) {unknown} are not cameras of the rig, expected names among {list(rig.names)}")


def _estimate_view(
    name: str, source: ViewSource, estimator: HandEstimator, report: Callable[[int], None]
) -> tuple[ViewKeypoints, np.ndarray, dict, list[str]]:
    with _open_view(source) as reader:
        keypoints = estimator.estimate_video(reader.frames(decode=estimator.needs_pixels), report, view=name)
        timestamps, source = reader.timestamps()
        if keypoints.num_frames != reader.frames_read:
            raise DemoDiffusionError(f"estimator {estimator.name!r} returned {keypoints.num_frames} frames for view "
                                     f"{name!r}, whose video has {reader.frames_read}; expected one per frame")
        info = reader.info
        view = {"video": str(reader.path), "width": info.width, "height": info.height, "fps": info.fps,
                "frames": reader.frames_read, "timestamp_source": source, **keypoints.summary()}
        return keypoints, timestamps, view, list(reader.notes)


def process_demo(
    rig: CameraRig,
    videos: Mapping[str, ViewSource],
    estimator: HandEstimator,
    config: ProcessConfig | None = None,
    progress: JobProgress | None = None,
) -> tuple[HandTrajectory, ProcessReport]:
    """Turn synchronized multi-view videos of a hand into a `HandTrajectory`.

    Args:
        rig: the calibrated cameras; every view must be one of them.
        videos: view (rig camera name) -> video file (or a `ViewSource` opener);
            at least 2.
        estimator: the per-view hand estimator.
        config: triangulation, filtering, sync and rate settings.
        progress: called as progress(fraction, message).

    Returns:
        (trajectory in the rig's world frame, report).

    Raises:
        VideoError: a video cannot be read. SyncError: the views cannot be matched in
        time. ValidationError: a view is not in the rig, or its size differs from its
        camera's. DemoDiffusionError: no keypoint could be triangulated.
    """
    start = time.perf_counter()
    config = config or ProcessConfig()
    _check_views(rig, videos)
    unknown_offsets = [v for v in config.offsets_s if v not in videos]
    if unknown_offsets:
        raise ValidationError(f"offsets for view(s) {unknown_offsets} without a video, expected some of {list(videos)}")
    say = progress or (lambda fraction, message: None)
    paths = {v: p if callable(p) else Path(p) for v, p in videos.items()}
    counts = {}
    for v, path in paths.items():  # fail fast: every video opens and matches its camera
        with _open_view(path) as reader:
            cam = rig.camera(v)
            info = reader.info
            if (info.width, info.height) != (cam.width, cam.height):
                raise ValidationError(f"view {v!r}: video {reader.path} is {info.width}x{info.height} but the rig's camera is "
                                      f"{cam.width}x{cam.height}; expected the calibrated image size")
            counts[v] = info.frame_count
    total = sum(counts.values()) or len(paths)
    done = 0.0
    estimated: dict[str, ViewKeypoints] = {}
    timestamps: dict[str, np.ndarray] = {}
    views: dict[str, dict] = {}
    notes: list[str] = []
    for v, path in paths.items():
        weight = counts[v] if sum(counts.values()) else 1
        base = done

        def report(n: int, v: str = v, base: float = base, weight: float = weight) -> None:
            frac = min(n / counts[v], 1.0) if counts[v] else 0.0
            say(_ESTIMATION_SHARE * (base + frac * weight) / total, f"{estimator.name}: view {v} frame {n}")

        say(_ESTIMATION_SHARE * base / total, f"{estimator.name}: view {v}")
        kp, ts, info, view_notes = _estimate_view(v, path, estimator, report)
        estimated[v], timestamps[v], views[v] = kp, ts + float(config.offsets_s.get(v, 0.0)), info
        notes += view_notes
        done += weight

    say(_ESTIMATION_SHARE, "synchronizing views")
    sync = synchronize(timestamps, tolerance_s=config.tolerance_s, max_drop_fraction=config.max_drop_fraction)
    for v in sync.views:
        if sync.unused[v]:
            notes.append(f"view {v}: {sync.unused[v]} of its {sync.frames[v]} frames unused by the synchronization")
    names = sync.views
    selected = {v: estimated[v].take(sync.indices[v]) for v in names}
    kp2d = Keypoints2D(names, np.stack([selected[v].points for v in names]),
                       np.stack([selected[v].confidence for v in names]), sync.timestamps)
    for v in names:
        votes = [h for h in selected[v].handedness if h is not None]
        other = sum(h != config.handedness for h in votes)
        if votes and other > len(votes) / 2:
            notes.append(f"view {v}: the estimator saw a {'left' if config.handedness == 'right' else 'right'} hand in "
                         f"{other} of {len(votes)} frames, but the demo is processed as {config.handedness}")

    say(_ESTIMATION_SHARE, "triangulating")
    tri = triangulate(rig, kp2d, config.triangulation,
                      progress=lambda d, t: say(_ESTIMATION_SHARE + (1 - _ESTIMATION_SHARE) * 0.9 * d / t, "triangulating"))
    if not tri.valid.any():
        seen = {v: int(selected[v].detected.sum()) for v in names}
        raise DemoDiffusionError(f"no keypoint could be triangulated from {sync.num_frames} synchronized frames "
                                 f"(frames with a hand per view: {seen}); expected the hand in at least 2 views")
    rate = config.rate_hz
    if rate is None:
        rate = 1.0 / float(np.median(np.diff(sync.timestamps))) if sync.num_frames > 1 else (
            views[sync.reference]["fps"] or 1.0)
    traj = to_hand_trajectory(tri, rate_hz=rate, timestamps=sync.timestamps, handedness=config.handedness)
    filtering = None
    if config.filtering is not None:
        say(1 - (1 - _ESTIMATION_SHARE) * 0.1, "filtering")
        traj, filtering = config.filtering.apply(traj)
    say(1.0, "done")
    return traj, ProcessReport(
        views=views, sync=sync, keypoints2d=kp2d, triangulation=tri, filtering=filtering, rate_hz=float(rate),
        estimator=estimator.name, notes=tuple(notes), seconds=time.perf_counter() - start,
    )
