"""The per-view hand estimator interface: frames in, 21 keypoints in pixels out.

Every estimator returns, per frame of one camera view, the 21 hand keypoints in
pixels (OpenCV convention: x right, y down, pixel centres at integers; keypoint
order as in `demodiffusion_core.types.HandTrajectory`), a confidence in [0, 1] per
keypoint and the handedness. A frame without the hand is `None` from `estimate` and a
row of NaN points with confidence 0 in `ViewKeypoints`: "no hand" is never zeros.

Two kinds of estimator:
- `FrameHandEstimator`: looks at the pixels of each frame (MediaPipe); it implements
  `estimate(frame_rgb)` and gets `estimate_video` from this base.
- sequence estimators (`SyntheticEstimator`, `ImportedEstimator`): keypoints are known
  per frame index, not computed from pixels (`needs_pixels` is False); they implement
  `estimate_video` only, and only count the frames they are given (which may be None).
"""
from __future__ import annotations

import abc
import contextlib
from dataclasses import dataclass
from typing import Callable, ContextManager, Iterable, Sequence

import numpy as np

from demodiffusion_core.checks import as_array
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.types import NUM_KEYPOINTS, Handedness

#: Called after each frame with the number of frames processed so far.
FrameProgress = Callable[[int], None]

HANDEDNESS: tuple[str, ...] = ("right", "left")


def check_handedness(name: str, value: object, *, allow_none: bool = False) -> str | None:
    """'right' or 'left' (or None when allowed), else a ValidationError."""
    if value is None and allow_none:
        return None
    if value not in HANDEDNESS:
        expected = "'right', 'left' or None" if allow_none else "'right' or 'left'"
        raise ValidationError(f"{name}: {value!r}, expected {expected}")
    return str(value)


@dataclass(frozen=True, eq=False)
class HandDetection:
    """One hand found in one image.

    Attributes:
        points_px: (21, 2) float64 pixel coordinates (x right, y down), finite.
        confidence: (21,) float64 in [0, 1], per keypoint.
        handedness: "right" or "left" (the person's hand, not the image side).
        score: detection score in [0, 1].
    """

    points_px: np.ndarray
    confidence: np.ndarray
    handedness: Handedness
    score: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "points_px", as_array("points_px", self.points_px, (NUM_KEYPOINTS, 2)))
        conf = as_array("confidence", self.confidence, (NUM_KEYPOINTS,))
        if np.any((conf < 0) | (conf > 1)):
            raise ValidationError("confidence: values outside [0, 1], expected [0, 1]")
        object.__setattr__(self, "confidence", conf)
        check_handedness("handedness", self.handedness)
        score = float(self.score)
        if not 0 <= score <= 1:
            raise ValidationError(f"score: {self.score!r}, expected a number in [0, 1]")
        object.__setattr__(self, "score", score)


@dataclass(frozen=True, eq=False)
class ViewKeypoints:
    """The hand in every frame of one view.

    Attributes:
        points: (T, 21, 2) float64 pixels; NaN where the keypoint was not seen (a
            whole NaN row where no hand was found).
        confidence: (T, 21) float64 in [0, 1]; 0 wherever the point is NaN.
        handedness: (T,) "right", "left" or None (no hand) per frame.
    """

    points: np.ndarray
    confidence: np.ndarray
    handedness: tuple[str | None, ...]

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=np.float64, copy=True)
        if pts.ndim != 3 or pts.shape[1:] != (NUM_KEYPOINTS, 2):
            raise ValidationError(f"points: shape {pts.shape}, expected (T, {NUM_KEYPOINTS}, 2)")
        if np.isinf(pts).any():
            raise ValidationError("points: infinite values, expected finite pixels or NaN for not seen")
        seen = np.isfinite(pts).all(axis=-1)
        pts[~seen] = np.nan
        pts.setflags(write=False)
        conf = np.array(as_array("confidence", self.confidence, (len(pts), NUM_KEYPOINTS)))
        if np.any((conf < 0) | (conf > 1)):
            raise ValidationError("confidence: values outside [0, 1], expected [0, 1]")
        conf[~seen] = 0.0
        conf.setflags(write=False)
        hand = tuple(self.handedness)
        if len(hand) != len(pts):
            raise ValidationError(f"handedness: {len(hand)} entries for {len(pts)} frames, expected one per frame")
        for i, h in enumerate(hand):
            check_handedness(f"handedness[{i}]", h, allow_none=True)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "confidence", conf)
        object.__setattr__(self, "handedness", hand)

    @classmethod
    def from_detections(cls, detections: Sequence[HandDetection | None]) -> "ViewKeypoints":
        """Stack per-frame detections (None = no hand)."""
        n = len(detections)
        pts = np.full((n, NUM_KEYPOINTS, 2), np.nan)
        conf = np.zeros((n, NUM_KEYPOINTS))
        for i, d in enumerate(detections):
            if d is not None:
                pts[i], conf[i] = d.points_px, d.confidence
        return cls(pts, conf, tuple(None if d is None else d.handedness for d in detections))

    @property
    def num_frames(self) -> int:
        return len(self.points)

    @property
    def detected(self) -> np.ndarray:
        """(T,) bool, True where at least one keypoint was seen."""
        return np.isfinite(self.points).all(axis=-1).any(axis=-1)

    def take(self, indices: np.ndarray) -> "ViewKeypoints":
        """The frames at `indices` (a synchronization's selection), in that order."""
        idx = np.asarray(indices, dtype=np.int64)
        return ViewKeypoints(self.points[idx], self.confidence[idx], tuple(self.handedness[i] for i in idx))

    def summary(self) -> dict:
        """JSON-ready counts: frames, frames with a hand, handedness votes."""
        hands = [h for h in self.handedness if h is not None]
        return {
            "frames": self.num_frames,
            "frames_with_hand": int(self.detected.sum()),
            "right": hands.count("right"),
            "left": hands.count("left"),
            "mean_confidence": float(self.confidence[self.detected].mean()) if self.detected.any() else 0.0,
        }


class HandEstimator(abc.ABC):
    """Estimates one hand's 21 keypoints in every frame of one camera view.

    Attributes:
        name: short name used in reports ("mediapipe", "synthetic", "imported").
        needs_pixels: False when the estimator only counts frames (its keypoints are
            known per frame index); the caller may then pass None for each frame and
            skip decoding.
    """

    name: str = "estimator"
    needs_pixels: bool = True

    @abc.abstractmethod
    def estimate_video(
        self,
        frames: Iterable[np.ndarray | None],
        progress: FrameProgress | None = None,
        *,
        view: str | None = None,
    ) -> ViewKeypoints:
        """Keypoints for every frame of one view, in order.

        Args:
            frames: (H, W, 3) uint8 RGB images, one per frame (None allowed when
                `needs_pixels` is False).
            progress: called with the number of frames done after each frame.
            view: the camera's name in the rig (used by estimators whose keypoints
                are stored per camera).
        """

    def close(self) -> None:
        """Release what the estimator holds (models, graphs)."""

    def __enter__(self) -> "HandEstimator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FrameHandEstimator(HandEstimator):
    """An estimator that looks at each frame's pixels.

    `estimate_video` runs `video_session()`'s detector over the view's frames, which must
    all have one size; by default that is `estimate` itself (every frame alone).
    """

    @abc.abstractmethod
    def estimate(self, frame_rgb: np.ndarray) -> HandDetection | None:
        """The hand in one (H, W, 3) uint8 RGB image, or None when there is none."""

    def video_session(self) -> ContextManager[Callable[[np.ndarray], HandDetection | None]]:
        """A detector for the consecutive frames of one view (one that may track)."""
        return contextlib.nullcontext(self.estimate)

    def estimate_video(
        self,
        frames: Iterable[np.ndarray | None],
        progress: FrameProgress | None = None,
        *,
        view: str | None = None,
    ) -> ViewKeypoints:
        detections = []
        with self.video_session() as detect:
            size = None
            for i, frame in enumerate(frames):
                frame = check_frame(frame, f"{view or 'view'} frame {i}")
                if size is None:
                    size = frame.shape
                elif frame.shape != size:
                    raise ValidationError(
                        f"{view or 'view'} frame {i}: shape {frame.shape}, expected {size} like the frames before"
                    )
                detections.append(detect(frame))
                if progress is not None:
                    progress(i + 1)
        return ViewKeypoints.from_detections(detections)


def check_frame(frame: object, label: str = "frame") -> np.ndarray:
    """An (H, W, 3) uint8 RGB image, C-contiguous, else a ValidationError."""
    if not isinstance(frame, np.ndarray):
        raise ValidationError(f"{label}: {type(frame).__name__}, expected an (H, W, 3) uint8 RGB array")
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.shape[0] == 0 or frame.shape[1] == 0:
        raise ValidationError(f"{label}: shape {frame.shape}, expected (H, W, 3) RGB")
    if frame.dtype != np.uint8:
        raise ValidationError(f"{label}: dtype {frame.dtype}, expected uint8")
    return np.ascontiguousarray(frame)


def count_frames(frames: Iterable[object], progress: FrameProgress | None = None) -> int:
    """How many frames an iterable yields (consumed), reporting progress."""
    n = 0
    for n, _ in enumerate(frames, start=1):
        if progress is not None:
            progress(n)
    return n


class PerViewKeypointsEstimator(HandEstimator):
    """Keypoints already known for every frame of every view (imported or synthetic).

    `estimate_video(frames, view=NAME)` counts the frames it is given (their pixels
    are not looked at) and returns NAME's keypoints, after checking that there is one
    keypoint row per frame: a keypoint file made for another video is an error, not a
    silent truncation.

    Args:
        views: camera name -> its keypoints.
        source: where the keypoints came from, for messages ("kp2d.npz", ...).
    """

    needs_pixels = False

    def __init__(self, views: dict[str, ViewKeypoints], source: str) -> None:
        if not views:
            raise ValidationError(f"{source}: no views, expected keypoints for at least one camera")
        self.views = dict(views)
        self.source = source

    def view_keypoints(self, view: str | None) -> ViewKeypoints:
        if view is None and len(self.views) == 1:
            return next(iter(self.views.values()))
        if view not in self.views:
            raise ValidationError(f"{self.source}: no keypoints for view {view!r}, expected one of {sorted(self.views)}")
        return self.views[view]

    def estimate_video(
        self,
        frames: Iterable[np.ndarray | None],
        progress: FrameProgress | None = None,
        *,
        view: str | None = None,
    ) -> ViewKeypoints:
        known = self.view_keypoints(view)
        n = count_frames(frames, progress)
        if n != known.num_frames:
            raise ValidationError(
                f"{self.source}: view {view!r} has keypoints for {known.num_frames} frames but its video has {n}; "
                "expected one keypoint row per video frame"
            )
        return known
