"""Hand teleoperation: the robot follows a live tracked hand.

The live path, one capture at a time: per-view 2D keypoints (MediaPipe in video mode
on each camera's frames, or any source of detections) -> triangulation in the robot
base frame (`capture.triangulation`) -> the causal filter (`hand.live_filter`; the
offline zero-phase filter cannot run live) -> retargeting of that one frame (the
paper's A, B, C construction, `retarget.gripper`) -> an `OperatorInput` for the
teleop controller (IK and actions happen there), stamped with the capture time.

- `LiveViews`: one synchronized capture of every view's 2D keypoints;
- `ImageViews`: per-camera video-mode detectors turning frames into `LiveViews`;
- `LiveHandTracker`: views -> filtered keypoints -> TCP pose and gripper closing;
- `HandTeleop`: a `HandSource` + tracker feeding a controller, as the loop's
  `before_tick`; the clutch is the operator's (`clutch`), a lost hand lets the
  dead-man stop act. Pipelined (`budget_s`), the capture is estimated and tracked in
  a worker thread: the tick waits for it at most `budget_s`, and a capture that takes
  longer is pushed when it is ready and followed at the next tick, so slow estimation
  lowers how often the hand is sampled, not the control rate.

Each `TrackedHand` carries its stage times (`stages`, seconds): how long the capture
waited before it was read, the read itself (capture and per-view estimation), the
slowest view's estimator and all views' together (what running them in parallel
saves), triangulation, the causal filter, retargeting, and the time from capture to
the input being handed to the controller.
"""
from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol, Sequence

import numpy as np

from demodiffusion_core.capture.keypoints2d import Keypoints2D
from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.capture.triangulation import TriangulationConfig, triangulate
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.hand.estimators.base import FrameHandEstimator, HandDetection, check_frame
from demodiffusion_core.hand.estimators.mediapipe import MediaPipeConfig
from demodiffusion_core.hand.live_filter import LiveFilterConfig, LiveHandFilter
from demodiffusion_core.retarget.gripper import INDEX_TIP, OTHER_TIPS, THUMB_TIP, WRIST, finger_points, gripper_frames
from demodiffusion_core.teleop.controller import OperatorInput, TeleopController
from demodiffusion_core.teleop.worker import BackgroundJob
from demodiffusion_core.types import NUM_KEYPOINTS, RetargetParams

#: MediaPipe as live teleop runs it: one hand (video mode then tracks it from frame to
#: frame instead of also running the palm detector on every frame to look for a second
#: one) and the lite landmark model (model_complexity 0: about 40 % less time per view
#: than the full one; `bench teleop`'s `accuracy` measures both on the drawn hand).
LIVE_MEDIAPIPE = MediaPipeConfig(max_num_hands=1, model_complexity=0)
#: A pipelined tick waits for its capture at most this fraction of the control period
#: (the rest is for the IK, sending and the scheduling delays of a loaded machine; the
#: assist falls back on its refined chunk). Two lite views take 13-25 ms here.
PIPELINE_BUDGET_FRACTION = 0.5


@dataclass(frozen=True, eq=False)
class LiveViews:
    """One capture of every view.

    Attributes:
        cameras: (C,) camera names (as in the rig).
        points: (C, 21, 2) pixels, NaN where a view did not see a keypoint.
        confidence: (C, 21) in [0, 1], 0 where not seen.
        time: capture time, seconds on the teleop loop's clock.
        estimate_s: (C,) wall seconds each view's estimator took (empty where the
            keypoints came from elsewhere).
    """

    cameras: tuple[str, ...]
    points: np.ndarray
    confidence: np.ndarray
    time: float
    estimate_s: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        C = len(self.cameras)
        pts = np.asarray(self.points, dtype=np.float64)
        conf = np.asarray(self.confidence, dtype=np.float64)
        if pts.shape != (C, NUM_KEYPOINTS, 2) or conf.shape != (C, NUM_KEYPOINTS):
            raise ValidationError(f"views: points {pts.shape} / confidence {conf.shape}, expected ({C}, 21, 2) / ({C}, 21)")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "confidence", conf)

    @classmethod
    def from_detections(cls, detections: dict[str, HandDetection | None], time: float,
                        estimate_s: tuple[float, ...] = ()) -> "LiveViews":
        names = tuple(detections)
        pts = np.full((len(names), NUM_KEYPOINTS, 2), np.nan)
        conf = np.zeros((len(names), NUM_KEYPOINTS))
        for c, name in enumerate(names):
            d = detections[name]
            if d is not None:
                pts[c], conf[c] = d.points_px, d.confidence
        return cls(names, pts, conf, time, tuple(estimate_s))


class HandSource(Protocol):
    """Live captures: `read(now)` returns the newest capture (or None: nothing new)."""

    def read(self, now: float) -> LiveViews | None: ...


class ImageViews:
    """Per-camera video-mode detectors (one tracking graph per camera): frames -> LiveViews.

    Use as a context manager (it opens and closes the graphs)."""

    def __init__(self, estimator: FrameHandEstimator, cameras: Sequence[str], *, parallel: bool = True) -> None:
        self.estimator = estimator
        self.cameras = tuple(cameras)
        self.parallel = parallel and len(self.cameras) > 1
        self._stack = contextlib.ExitStack()
        self._detect: dict[str, Callable[[np.ndarray], HandDetection | None]] = {}
        self._pool = None

    def __enter__(self) -> "ImageViews":
        for name in self.cameras:
            self._detect[name] = self._stack.enter_context(self.estimator.video_session())
        if self.parallel:  # one worker per view: the graphs run their native code outside the GIL
            from concurrent.futures import ThreadPoolExecutor

            self._pool = self._stack.enter_context(ThreadPoolExecutor(len(self.cameras), "teleop-view"))
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()
        self._detect.clear()
        self._pool = None

    def detect(self, frames: dict[str, np.ndarray], time: float) -> LiveViews:
        """The hand in one frame (H, W, 3) uint8 RGB per camera, captured at `time`
        (the views are estimated in parallel threads unless `parallel=False`)."""
        missing = [c for c in self.cameras if c not in frames]
        if missing or not self._detect:
            raise ValidationError(f"frames: missing cameras {missing}" if missing else "ImageViews used outside `with`")
        checked = {c: check_frame(frames[c], c) for c in self.cameras}
        if self._pool is None:
            done = {c: self._timed(c, checked[c]) for c in self.cameras}
        else:
            futures = {c: self._pool.submit(self._timed, c, checked[c]) for c in self.cameras}
            done = {c: futures[c].result() for c in self.cameras}
        return LiveViews.from_detections({c: d for c, (d, _) in done.items()}, time,
                                         tuple(s for _, s in done.values()))

    def _timed(self, camera: str, frame: np.ndarray) -> tuple[HandDetection | None, float]:
        start = time.perf_counter()
        detection = self._detect[camera](frame)
        return detection, time.perf_counter() - start


@dataclass(frozen=True, eq=False)
class TrackedHand:
    """One tracked frame.

    Attributes:
        time: capture time, seconds.
        keypoints: (21, 3) filtered keypoints, NaN where invalid.
        tcp_pose: (4, 4) retargeted TCP target, or None where this frame defines none
            (the wrist not measured in this capture, fingers missing, or collinear).
        opening: normalized opening |B - C| / max_width in [0, 1] (None with no pose).
        gripper_closing: command in [0, 1] (1 closed: below the close threshold).
        triangulated: (21,) bool, keypoints the views agreed on this frame.
        rejected: (21,) bool, glitches the live filter rejected.
        stages: wall seconds per stage (the module docstring): "triangulate",
            "filter", "retarget" from the tracker; "wait", "read", "estimate",
            "estimate_sum" and "capture_to_input" added by `HandTeleop`.
    """

    time: float
    keypoints: np.ndarray
    tcp_pose: np.ndarray | None
    opening: float | None
    gripper_closing: float | None
    triangulated: np.ndarray
    rejected: np.ndarray
    stages: Mapping[str, float] = field(default_factory=dict)


def retarget_frame(keypoints: np.ndarray, valid: np.ndarray, params: RetargetParams) -> tuple[np.ndarray, float] | None:
    """The TCP pose (4, 4) and normalized opening of one frame (21, 3), or None when
    the wrist, thumb tip or finger tips are missing or collinear (as `retarget`)."""
    needed = [WRIST, THUMB_TIP] + ([INDEX_TIP] if params.variant == "thumb-index" else list(OTHER_TIPS))
    if not np.all(valid[needed]):
        return None
    A, B, C = finger_points(keypoints[None], params.variant)
    R, ok = gripper_frames(A, B, C)
    if not ok[0]:
        return None
    pose = np.eye(4)
    pose[:3, :3] = R[0]
    pose[:3, 3] = A[0] + R[0] @ np.asarray(params.tool_offset)
    opening = float(np.clip(np.linalg.norm(B[0] - C[0]) / params.max_width, 0.0, 1.0))
    return pose, opening


class LiveHandTracker:
    """See the module docstring.

    Args:
        rig: the calibrated cameras (robot base frame).
        params: retargeting (variant, tool offset, gripper width, close threshold);
            its offline filter settings are not used (the live filter replaces them).
        filter_config: the causal filter.
        triangulation: triangulation settings.
    """

    def __init__(self, rig: CameraRig, params: RetargetParams | None = None,
                 filter_config: LiveFilterConfig | None = None,
                 triangulation: TriangulationConfig | None = None) -> None:
        self.rig = rig
        self.params = params or RetargetParams()
        self.filter = LiveHandFilter(filter_config or LiveFilterConfig(outlier_threshold_m=self.params.outlier_threshold,
                                                                       max_gap_s=self.params.max_gap_s))
        self.triangulation = triangulation or TriangulationConfig()

    def update(self, views: LiveViews) -> TrackedHand:
        t0 = time.perf_counter()
        kp2d = Keypoints2D(views.cameras, views.points[:, None], views.confidence[:, None])
        tri = triangulate(self.rig, kp2d, self.triangulation)
        t1 = time.perf_counter()
        filtered = self.filter.update(tri.points[0], views.time)
        t2 = time.perf_counter()
        # A target needs a wrist measured in this capture: held keypoints bridge a dropped
        # finger tip, but never make a lost hand look like fresh input to the dead-man stop.
        measured = filtered.valid[WRIST] and not filtered.held[WRIST]
        frame = retarget_frame(filtered.keypoints, filtered.valid, self.params) if measured else None
        stages = {"triangulate": t1 - t0, "filter": t2 - t1, "retarget": time.perf_counter() - t2}
        if frame is None:
            return TrackedHand(views.time, filtered.keypoints, None, None, None, tri.valid[0], filtered.rejected, stages)
        pose, opening = frame
        closing = 1.0 if opening < self.params.close_threshold else 1.0 - opening
        return TrackedHand(views.time, filtered.keypoints, pose, opening, closing, tri.valid[0], filtered.rejected,
                           stages)


class HandTeleop:
    """A live hand driving a teleop controller: call `tick(now)` before each control
    tick (the loop's `before_tick`). Thread-safe clutch.

    Args:
        source: the live captures.
        tracker: views -> tracked hand.
        controller: where the targets go.
        budget_s: None: each tick reads, tracks and pushes in the caller's thread.
            Else pipelined (the module docstring): a tick starts the next capture in a
            worker thread (unless the previous one is still being estimated) and waits
            for it at most this many seconds.
        clock: the loop's clock (seconds), for the stage times.
        on_tracked: called with every tracked frame (in the thread that tracked it).
    """

    def __init__(self, source: HandSource, tracker: LiveHandTracker, controller: TeleopController, *,
                 budget_s: float | None = None, clock: Callable[[], float] = time.monotonic,
                 on_tracked: Callable[[TrackedHand], None] | None = None) -> None:
        if budget_s is not None and not budget_s >= 0:
            raise ValidationError(f"budget_s: {budget_s}, expected seconds >= 0 (or None: not pipelined)")
        self.source = source
        self.tracker = tracker
        self.controller = controller
        self.budget_s = budget_s
        self.clock = clock
        self.on_tracked = on_tracked
        self.last: TrackedHand | None = None
        self.frames = 0
        self.tracked = 0
        self._clutch = threading.Event()
        self._job = BackgroundJob("teleop-hand") if budget_s is not None else None

    @property
    def clutch(self) -> bool:
        return self._clutch.is_set()

    def set_clutch(self, held: bool) -> None:
        """The operator holds (True) or releases (False) the clutch."""
        if held:
            self._clutch.set()
        else:
            self._clutch.clear()
            self.controller.release()

    def tick(self, now: float) -> None:
        """Before the control tick at `now`: read, track and push the newest capture
        (pipelined: start that in the worker and wait for it at most `budget_s`)."""
        if self._job is None:
            self._process(now)
            return
        self._job.submit(lambda: self._process(now))  # skipped while the previous capture is in work
        self._job.wait(max(0.0, now + self.budget_s - self.clock()))

    def close(self) -> None:
        """End the pipeline's worker (after the capture in work)."""
        if self._job is not None:
            self._job.close()

    def _process(self, now: float) -> None:
        start = self.clock()
        t0 = time.perf_counter()
        views = self.source.read(now)
        read_s = time.perf_counter() - t0
        if views is None:
            return
        self.frames += 1
        tracked = self.tracker.update(views)
        stages = {"wait": max(0.0, start - views.time), "read": read_s,
                  **({"estimate": max(views.estimate_s), "estimate_sum": sum(views.estimate_s)} if views.estimate_s else {}), **tracked.stages,
                  "capture_to_input": self.clock() - views.time}
        tracked = dataclasses.replace(tracked, stages=stages)
        self.last = tracked
        if self.on_tracked is not None:
            self.on_tracked(tracked)
        if tracked.tcp_pose is None:  # no hand: no fresh input, the dead-man stop acts after 0.5 s
            return
        self.tracked += 1
        self.controller.push(OperatorInput(tracked.tcp_pose, tracked.gripper_closing, tracked.time, self.clutch))


class CameraHandSource:
    """Live cameras as a `HandSource`: one grabber thread per camera keeps its newest
    frame; `read(now)` runs the per-view video-mode detectors (`ImageViews`) on the
    newest frame of every camera once each has a frame newer than the last read, and
    stamps the capture with the oldest of their capture times on the caller's clock.

    Args:
        sources: opened cameras (`capture.live.FrameSource`), named as in the rig.
        views: the per-camera detectors, entered (`with ImageViews(...)`).
        clock: the teleop loop's clock (seconds, monotonic).
    """

    def __init__(self, sources: Sequence, views: ImageViews, clock: Callable[[], float]) -> None:
        import time as _time

        self.sources = list(sources)
        self.views = views
        self.clock = clock
        self._wall_ns = _time.time_ns
        self._latest: dict[str, tuple[np.ndarray, int]] = {}
        self._used: dict[str, int] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._grab, args=(s,), name=f"teleop-grab-{s.name}", daemon=True)
                         for s in self.sources]
        for t in self._threads:
            t.start()

    def _grab(self, source) -> None:  # noqa: ANN001 - a FrameSource
        while not self._stop.is_set():
            got = source.read()
            if got is None:
                return
            with self._lock:
                self._latest[source.name] = got

    def read(self, now: float) -> LiveViews | None:
        with self._lock:
            frames = dict(self._latest)
        names = [s.name for s in self.sources]
        if any(n not in frames or frames[n][1] == self._used.get(n) for n in names):
            return None  # not every camera has a new frame yet
        for n in names:
            self._used[n] = frames[n][1]
        oldest_ns = min(frames[n][1] for n in names)
        captured = self.clock() - (self._wall_ns() - oldest_ns) / 1e9
        return self.views.detect({n: frames[n][0] for n in names}, captured)

    def close(self) -> None:
        self._stop.set()
        for s in self.sources:
            s.close()
        for t in self._threads:
            t.join(timeout=1.0)
