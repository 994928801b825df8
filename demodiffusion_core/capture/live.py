"""Live capture: find the cameras present, grab from several at once, record to MCAP.

Cameras:
- OpenCV (V4L2 on Linux): `list_cameras` probes indices 0..max_index-1 (on Linux only
  those with a /dev/videoN node, so a machine without cameras answers at once) and
  keeps those that deliver a frame.
- Intel RealSense through `pyrealsense2`, when it is installed (an optional extra;
  it needs the system's libusb): every connected device's colour stream, by serial.
  A RealSense also shows V4L2 nodes, so it may be listed a second time as OpenCV
  devices; record it through its serial.

Recording (`record`): one thread per camera grabs frames, stamps each with the host
clock right after it arrives (RealSense: the device's global timestamp, which the
SDK keeps on the host clock) and JPEG-encodes it; the main thread writes them to an
MCAP file as they come:
- `/cameras/<name>/image`: `foxglove.CompressedImage` (JPEG), log time = capture time;
- `/cameras/transforms`: one `foxglove.FrameTransforms` with every camera's pose in
  the rig's world frame (when a rig is given);
- `/sync/frames`: one message per synchronized frame set, {timestamp, frames:
  {camera: sequence number on its image topic}}, matched afterwards by time
  (`capture.video.synchronize`);
- attachment `rig.json` (the rig JSON) and metadata `recording` (cameras, sizes,
  frame counts, measured rates, synchronization summary or why it failed) and `rig`.

A source is any object with the small `FrameSource` interface below, so recording
is tested with fake sources on a machine without cameras.

Reading back (`read_recording`): the attached rig and one `RecordedView` per camera,
which reads like a video file, so `process_demo` processes a recording as it does
videos (timestamps are the true capture times, on one clock for all cameras).
"""
from __future__ import annotations

import base64
import json
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol, Sequence

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.capture.video import SyncError, VideoInfo, synchronize
from demodiffusion_core.errors import DemoDiffusionError, ValidationError
from demodiffusion_core.logs.mcap_io import McapLogWriter, read_mcap, timestamp, vector3

#: OpenCV indices probed by default.
MAX_PROBE_INDEX = 10
IMAGE_SCHEMA = "foxglove.CompressedImage"
SYNC_SCHEMA = "demodiffusion.SyncedFrames"
_SYNC_SCHEMA_JSON = {
    "title": SYNC_SCHEMA, "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frames": {"type": "object", "additionalProperties": {"type": "integer"},
                   "description": "camera name -> sequence number of its frame on /cameras/<name>/image"},
    },
    "required": ["timestamp", "frames"],
}


class CameraError(DemoDiffusionError):
    """A camera could not be found, opened or read."""


def image_topic(name: str) -> str:
    return f"/cameras/{name}/image"


# --------------------------------------------------------------------- sources


class FrameSource(Protocol):
    """What the recorder needs from a camera.

    Attributes:
        name: the camera's name (a rig camera's name when recording with a rig).
        width, height: frame size in pixels, known once opened.
    """

    name: str
    width: int
    height: int

    def read(self) -> tuple[np.ndarray, int] | None:
        """Block until the next frame: ((H, W, 3) uint8 RGB, capture time in ns on
        the host clock, `time.time_ns()`), or None when the camera failed or ended."""
        ...

    def close(self) -> None:
        ...


@dataclass(frozen=True)
class CameraInfo:
    """A camera found by `list_cameras`.

    Attributes:
        kind: "opencv" or "realsense".
        id: OpenCV index (as text) or RealSense serial number.
        label: a human-readable description (device node, product name).
        width, height: the size of a frame it delivered (OpenCV) or of its default
            colour stream (RealSense; 0 when unknown).
    """

    kind: str
    id: str
    label: str
    width: int
    height: int

    def to_dict(self) -> dict:
        return {"kind": self.kind, "id": self.id, "label": self.label, "width": self.width, "height": self.height}


def _backend() -> int:
    return cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY


def _candidate_indices(max_index: int) -> list[int]:
    if sys.platform.startswith("linux"):
        return [i for i in range(max_index) if os.path.exists(f"/dev/video{i}")]
    return list(range(max_index))


class OpenCVSource:
    """An OpenCV camera by index (V4L2 on Linux).

    Args:
        index: the OpenCV device index (/dev/video<index> on Linux).
        name: the camera's name in recordings.
        width, height, fps: requested mode (the camera may choose another; the frame
            size actually delivered is what `width`/`height` report).
    """

    def __init__(self, index: int, name: str, width: int | None = None, height: int | None = None,
                 fps: float | None = None) -> None:
        self.name = name
        self.index = index
        self._cap = cv2.VideoCapture(index, _backend())
        if not self._cap.isOpened():
            self._cap.release()
            raise CameraError(f"camera {name!r}: cannot open OpenCV device {index} (/dev/video{index}); "
                              "is it connected and not used by another program?")
        if width:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            self._cap.set(cv2.CAP_PROP_FPS, fps)
        ok, bgr = self._cap.read()
        if not ok:
            self._cap.release()
            raise CameraError(f"camera {name!r}: OpenCV device {index} opened but delivered no frame")
        self.height, self.width = bgr.shape[:2]

    def read(self) -> tuple[np.ndarray, int] | None:
        ok, bgr = self._cap.read()
        stamp = time.time_ns()
        if not ok:
            return None
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp

    def close(self) -> None:
        self._cap.release()


def _import_realsense():
    """The pyrealsense2 module, or None when it is not installed or cannot load."""
    try:
        import pyrealsense2 as rs
    except (ImportError, OSError):
        return None
    return rs


class RealSenseSource:
    """The colour stream of an Intel RealSense camera (pyrealsense2), by serial number.

    Frames are requested as RGB8; the timestamp is the frame's global time (the SDK's
    device clock mapped onto the host clock) when the device supports it, else the
    host time at arrival.
    """

    def __init__(self, serial: str, name: str, width: int = 640, height: int = 480, fps: int = 30) -> None:
        rs = _import_realsense()
        if rs is None:
            raise CameraError("RealSense: pyrealsense2 is not installed (pip install pyrealsense2; it needs libusb)")
        self._rs = rs
        self.name, self.serial, self.width, self.height = name, serial, width, height
        self._pipeline = rs.pipeline()
        config = rs.config()
        config.enable_device(serial)
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        try:
            self._pipeline.start(config)
        except RuntimeError as exc:
            raise CameraError(f"camera {name!r}: RealSense {serial} did not start {width}x{height}@{fps} ({exc})") from exc
        # Offset between the host clock (ns since the epoch) and the SDK's global time (ms).
        self._offset_ns: int | None = None

    def read(self) -> tuple[np.ndarray, int] | None:
        try:
            frames = self._pipeline.wait_for_frames(5000)
        except RuntimeError:
            return None
        arrived = time.time_ns()
        color = frames.get_color_frame()
        if not color:
            return None
        image = np.asanyarray(color.get_data()).copy()
        if color.get_frame_timestamp_domain() == self._rs.timestamp_domain.global_time:
            device_ns = int(color.get_timestamp() * 1e6)
            if self._offset_ns is None:
                self._offset_ns = arrived - device_ns
            return image, device_ns + self._offset_ns
        return image, arrived

    def close(self) -> None:
        try:
            self._pipeline.stop()
        except RuntimeError:
            pass


def list_cameras(max_index: int = MAX_PROBE_INDEX, *, realsense: bool = True) -> list[CameraInfo]:
    """The cameras present: OpenCV devices that deliver a frame, and RealSense devices.

    Args:
        max_index: OpenCV indices 0..max_index-1 are probed.
        realsense: also list RealSense devices (when pyrealsense2 is installed).
    """
    found = []
    if realsense and (rs := _import_realsense()) is not None:
        for dev in rs.context().query_devices():
            serial = dev.get_info(rs.camera_info.serial_number)
            product = dev.get_info(rs.camera_info.name)
            found.append(CameraInfo("realsense", serial, f"{product} (serial {serial})", 0, 0))
    for i in _candidate_indices(max_index):
        cap = cv2.VideoCapture(i, _backend())
        try:
            if not cap.isOpened():
                continue
            ok, frame = cap.read()
            if not ok or frame is None:
                continue  # a metadata node or a busy device
            found.append(CameraInfo("opencv", str(i), f"/dev/video{i}" if sys.platform.startswith("linux")
                                    else f"OpenCV device {i}", frame.shape[1], frame.shape[0]))
        finally:
            cap.release()
    return found


def no_cameras_message(max_index: int = MAX_PROBE_INDEX) -> str:
    realsense = "" if _import_realsense() is not None else "; pyrealsense2 not installed, RealSense not probed"
    return f"no cameras found (probed /dev/video0..{max_index - 1}{realsense})"


def open_sources(
    rig: CameraRig | None,
    assignment: dict[str, str] | None = None,
    *,
    max_index: int = MAX_PROBE_INDEX,
    fps: float | None = None,
) -> list[FrameSource]:
    """Open the cameras to record from.

    Args:
        rig: when given, one source per rig camera, opened at the rig's image size;
            a RealSense camera is matched by the rig camera's serial.
        assignment: rig camera name -> OpenCV index (as text) or RealSense serial;
            without it, rig cameras with a serial take the RealSense of that serial
            and the others take the remaining cameras in the order found.
        max_index: OpenCV indices probed.
        fps: requested frame rate.

    Raises:
        CameraError: no cameras at all ("no cameras found (probed ...)"), fewer than
            the rig needs, or one that fails to open.
    """
    found = list_cameras(max_index)
    if not found:
        raise CameraError(no_cameras_message(max_index))
    by_id = {c.id: c for c in found}
    if rig is None:
        names = [f"{c.kind}{c.id}" for c in found]
        plan = list(zip(names, found))
    else:
        assignment = dict(assignment or {})
        unknown = [n for n in assignment if n not in rig.names]
        if unknown:
            raise ValidationError(f"camera assignment for {unknown}, which the rig lacks; expected names among {list(rig.names)}")
        missing_ids = [i for i in assignment.values() if i not in by_id]
        if missing_ids:
            raise CameraError(f"camera id(s) {missing_ids} not found; present: {[c.id for c in found]}")
        for cam in rig.cameras:
            if cam.name not in assignment and cam.serial is not None and cam.serial in by_id:
                assignment[cam.name] = cam.serial
        free = [c for c in found if c.id not in assignment.values()]
        plan = []
        for cam in rig.cameras:
            if cam.name in assignment:
                plan.append((cam.name, by_id[assignment[cam.name]]))
            elif free:
                plan.append((cam.name, free.pop(0)))
        if len(plan) < len(rig):
            raise CameraError(f"the rig has {len(rig)} cameras ({', '.join(rig.names)}) but only {len(found)} were "
                              f"found ({', '.join(c.label for c in found)}); connect them or record fewer")
    sources: list[FrameSource] = []
    try:
        for name, info in plan:
            size = (rig.camera(name).width, rig.camera(name).height) if rig is not None else (None, None)
            if info.kind == "realsense":
                sources.append(RealSenseSource(info.id, name, size[0] or 640, size[1] or 480, int(fps or 30)))
            else:
                sources.append(OpenCVSource(int(info.id), name, size[0], size[1], fps))
    except BaseException:
        for s in sources:
            s.close()
        raise
    return sources


# -------------------------------------------------------------------- recording


@dataclass(frozen=True)
class RecordReport:
    """What a recording holds.

    Attributes:
        path: the MCAP file.
        seconds: wall time recorded.
        cameras: name -> {width, height, frames, fps (measured), read_failures}.
        sync: synchronization summary, or None when it failed (see sync_error).
        sync_error: why the frames could not be synchronized, else None.
        synced_frames: number of synchronized frame sets written.
    """

    path: Path
    seconds: float
    cameras: dict[str, dict]
    sync: dict | None
    sync_error: str | None
    synced_frames: int
    notes: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict:
        return {"path": str(self.path), "seconds": self.seconds, "cameras": self.cameras, "sync": self.sync,
                "sync_error": self.sync_error, "synced_frames": self.synced_frames, "notes": list(self.notes)}


@dataclass
class _Grabbed:
    camera: str
    stamp_ns: int
    jpeg: bytes


def _grab_loop(source: FrameSource, out: queue.Queue, stop: threading.Event, quality: int,
               failures: dict[str, int], errors: list[BaseException], max_failures: int) -> None:
    params = [cv2.IMWRITE_JPEG_QUALITY, quality]
    consecutive = 0
    try:
        while not stop.is_set():
            got = source.read()
            if got is None:
                failures[source.name] += 1
                consecutive += 1
                if consecutive >= max_failures:
                    return
                continue
            consecutive = 0
            rgb, stamp = got
            ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
            if not ok:
                raise CameraError(f"camera {source.name!r}: JPEG encoding failed")
            out.put(_Grabbed(source.name, int(stamp), buf.tobytes()))
    except BaseException as exc:  # reported by the main thread
        errors.append(exc)


def _transforms(rig: CameraRig, stamp_ns: int) -> dict:
    out = []
    for cam in rig.cameras:
        x, y, z, w = Rotation.from_matrix(cam.T_world_cam[:3, :3]).as_quat()
        out.append({"timestamp": timestamp(stamp_ns), "parent_frame_id": rig.world, "child_frame_id": cam.name,
                    "translation": vector3(cam.T_world_cam[:3, 3]), "rotation": {"x": x, "y": y, "z": z, "w": w}})
    return {"transforms": out}


def record(
    sources: Sequence[FrameSource],
    out: str | os.PathLike,
    seconds: float,
    *,
    rig: CameraRig | None = None,
    jpeg_quality: int = 90,
    overwrite: bool = False,
    max_drop_fraction: float = 0.2,
    max_consecutive_failures: int = 30,
    progress: Callable[[float, str], None] | None = None,
) -> RecordReport:
    """Record all `sources` at once for `seconds` into an MCAP file (module docstring).

    Args:
        sources: opened cameras (names unique; rig camera names when `rig` is given).
        out: the .mcap file to create.
        seconds: how long to record, wall time.
        rig: the calibrated rig, attached to the file; every source must be one of its
            cameras at its calibrated image size.
        jpeg_quality: 1-100.
        overwrite: replace an existing file.
        max_drop_fraction: passed to the synchronization.
        max_consecutive_failures: a camera that fails this many reads in a row stops.
        progress: called as progress(fraction, message).

    The sources are not closed here (the caller opened them).
    """
    if not sources:
        raise CameraError(no_cameras_message())
    names = [s.name for s in sources]
    if len(set(names)) != len(names):
        raise ValidationError(f"camera names {names}: expected unique names")
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValidationError(f"seconds: {seconds!r}, expected a duration > 0")
    if not 1 <= jpeg_quality <= 100:
        raise ValidationError(f"jpeg_quality: {jpeg_quality!r}, expected 1-100")
    if rig is not None:
        for s in sources:
            cam = rig.camera(s.name)
            if (s.width, s.height) != (cam.width, cam.height):
                raise CameraError(f"camera {s.name!r} delivers {s.width}x{s.height} but the rig calibrated it at "
                                  f"{cam.width}x{cam.height}; expected the calibrated size")
    say = progress or (lambda fraction, message: None)
    frames: dict[str, list[int]] = {n: [] for n in names}
    failures = {n: 0 for n in names}
    errors: list[BaseException] = []
    grabbed: queue.Queue = queue.Queue()
    stop = threading.Event()
    start_ns = time.time_ns()
    with McapLogWriter(out, overwrite=overwrite) as log:
        for n in names:
            log.channel(image_topic(n), IMAGE_SCHEMA)
        if rig is not None:
            log.attachment("rig.json", "application/json", json.dumps(rig.to_dict(), indent=2).encode(), start_ns)
            log.metadata("rig", {"world": rig.world, "cameras": list(rig.names)})
            log.channel("/cameras/transforms", "foxglove.FrameTransforms")
            log.write("/cameras/transforms", _transforms(rig, start_ns), start_ns)
        threads = [threading.Thread(target=_grab_loop, name=f"grab-{s.name}", daemon=True,
                                    args=(s, grabbed, stop, jpeg_quality, failures, errors, max_consecutive_failures))
                   for s in sources]
        t0 = time.monotonic()
        for t in threads:
            t.start()

        def write(item: _Grabbed) -> None:
            log.write(image_topic(item.camera), {"timestamp": timestamp(item.stamp_ns), "frame_id": item.camera,
                                                 "data": item.jpeg, "format": "jpeg"}, item.stamp_ns)
            frames[item.camera].append(item.stamp_ns)

        try:
            while (elapsed := time.monotonic() - t0) < seconds and not errors and any(t.is_alive() for t in threads):
                try:
                    write(grabbed.get(timeout=0.05))
                except queue.Empty:
                    pass
                say(min(elapsed / seconds, 1.0), f"{sum(map(len, frames.values()))} frames")
        finally:
            stop.set()
            for t in threads:
                t.join(timeout=10.0)
        if errors:
            raise errors[0]
        while True:
            try:
                write(grabbed.get_nowait())
            except queue.Empty:
                break
        elapsed = time.monotonic() - t0
        report = _sync_and_summarize(log, sources, frames, failures, elapsed, max_drop_fraction, start_ns)
    say(1.0, "done")
    return RecordReport(path=Path(out), **report)


def _sync_and_summarize(log: McapLogWriter, sources: Sequence[FrameSource], frames: dict[str, list[int]],
                        failures: dict[str, int], elapsed: float, max_drop_fraction: float, start_ns: int) -> dict:
    """Synchronize the recorded frames by time, write /sync/frames and the metadata."""
    notes = []
    cameras = {}
    for s in sources:
        stamps = np.array(frames[s.name], dtype=np.int64)
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9) if len(stamps) > 1 and stamps[-1] > stamps[0] else 0.0
        cameras[s.name] = {"width": s.width, "height": s.height, "frames": len(stamps), "fps": rate,
                           "read_failures": failures[s.name]}
        if not len(stamps):
            notes.append(f"camera {s.name}: recorded no frame")
    sync = sync_error = None
    synced = 0
    if all(frames.values()):
        # Host stamps can repeat (two frames in one clock tick) or step back (a clock
        # adjustment): keep the first frame of every strictly increasing run for matching.
        seconds = {}
        keep_index = {}
        for n, stamps in frames.items():
            s = (np.array(stamps, dtype=np.int64) - start_ns) / 1e9
            keep = np.concatenate([[True], np.diff(np.maximum.accumulate(s)) > 0])
            keep_index[n], seconds[n] = np.flatnonzero(keep), s[keep]
        try:
            result = synchronize(seconds, max_drop_fraction=max_drop_fraction)
        except SyncError as exc:
            sync_error = str(exc)
            notes.append(f"frames not synchronized: {exc}")
        else:
            sync = result.summary()
            log.channel("/sync/frames", SYNC_SCHEMA, _SYNC_SCHEMA_JSON)
            for k, t in enumerate(result.timestamps):
                stamp = start_ns + int(round(t * 1e9))
                log.write("/sync/frames", {"timestamp": timestamp(stamp), "frames": {
                    n: int(keep_index[n][result.indices[n][k]]) for n in result.views}}, stamp)
            synced = result.num_frames
    else:
        sync_error = "a camera recorded no frame"
    log.metadata("recording", {"cameras": cameras, "seconds": elapsed, "started_ns": start_ns, "sync": sync,
                               "sync_error": sync_error})
    return {"seconds": elapsed, "cameras": cameras, "sync": sync, "sync_error": sync_error, "synced_frames": synced,
            "notes": tuple(notes)}


# -------------------------------------------------------------------- reading back


class RecordedView:
    """One camera of a recording, read like a video (`capture.video.VideoReader`'s
    interface: `info`, `frames(decode=...)`, `timestamps()`, `frames_read`, `notes`).

    Timestamps are seconds from `origin_ns` (the recording's start), so the views of
    one recording share a clock and synchronize by their true capture times.
    """

    def __init__(self, path: Path, name: str, messages: Sequence, origin_ns: int) -> None:
        if not messages:
            raise CameraError(f"{path}: camera {name!r} has no frames in the recording")
        self.path, self.name = path, name
        self._messages = messages
        self._origin_ns = origin_ns
        first = _decode_jpeg(messages[0].data, path, name, 0)
        stamps = np.array([m.log_time_ns for m in messages], dtype=np.int64)
        fps = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9) if len(stamps) > 1 and stamps[-1] > stamps[0] else 0.0
        self.info = VideoInfo(path=path, width=first.shape[1], height=first.shape[0], fps=fps,
                              frame_count=len(messages))
        self._read = 0
        self.notes: list[str] = []

    def frames(self, *, decode: bool = True):
        for i, m in enumerate(self._messages):
            frame = _decode_jpeg(m.data, self.path, self.name, i) if decode else None
            if frame is not None and frame.shape[:2] != (self.info.height, self.info.width):
                raise CameraError(f"{self.path}: camera {self.name!r} frame {i} is {frame.shape[1]}x{frame.shape[0]}, "
                                  f"expected {self.info.width}x{self.info.height} like its first frame")
            self._read = i + 1
            yield frame

    @property
    def frames_read(self) -> int:
        return self._read

    def timestamps(self) -> tuple[np.ndarray, str]:
        stamps = np.array([m.log_time_ns for m in self._messages[: self._read]], dtype=np.int64)
        seconds = (stamps - self._origin_ns) / 1e9
        if len(seconds) > 1 and not np.all(np.diff(seconds) > 0):
            i = int(np.argmin(np.diff(seconds) > 0))
            raise CameraError(f"{self.path}: camera {self.name!r} frame times not increasing at frame {i + 1}")
        return seconds, "recording"

    def close(self) -> None:
        pass

    def __enter__(self) -> "RecordedView":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _decode_jpeg(data: object, path: Path, name: str, index: int) -> np.ndarray:
    if not isinstance(data, dict) or not isinstance(data.get("data"), str):
        raise CameraError(f"{path}: camera {name!r} message {index} is not a foxglove.CompressedImage")
    try:
        raw = base64.b64decode(data["data"], validate=True)
    except ValueError as exc:
        raise CameraError(f"{path}: camera {name!r} frame {index}: image data is not base64 ({exc})") from exc
    bgr = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise CameraError(f"{path}: camera {name!r} frame {index}: not a decodable {data.get('format', '?')} image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True, eq=False)
class Recording:
    """A recording made by `record`, read back.

    Attributes:
        path: the MCAP file.
        rig: the rig attached (rig.json), or None when recorded without one.
        views: camera name -> its frames, readable like a video.
        complete: the file was closed properly (a cut-off file is read to its last
            complete record).
    """

    path: Path
    rig: CameraRig | None
    views: dict[str, RecordedView]
    complete: bool


def read_recording(path: str | os.PathLike) -> Recording:
    """Read an MCAP recording of `record` (tolerates a file cut short).

    Raises:
        CameraError: no camera image topics; an image that does not decode.
        McapLogError: not an MCAP file, or damaged inside.
    """
    path = Path(path)
    contents = read_mcap(path)
    prefix, suffix = "/cameras/", "/image"
    topics = [t for t, schema in contents.topics.items()
              if t.startswith(prefix) and t.endswith(suffix) and schema == IMAGE_SCHEMA]
    if not topics:
        raise CameraError(f"{path}: no /cameras/<name>/image topics of {IMAGE_SCHEMA}; expected a capture recording")
    rig = None
    for att in contents.attachments:
        if att.name == "rig.json":
            try:
                rig = CameraRig.from_dict(json.loads(att.data), label=f"{path} rig.json")
            except ValueError as exc:
                raise CameraError(f"{path}: its rig.json attachment is not a rig ({exc})") from exc
    by_topic = {t: contents.on(t) for t in topics}
    started = [int(json.loads(contents.metadata["recording"]["started_ns"]))] if (
        "recording" in contents.metadata and "started_ns" in contents.metadata["recording"]) else []
    origin = min(started + [m[0].log_time_ns for m in by_topic.values() if m])
    views = {t[len(prefix):-len(suffix)]: RecordedView(path, t[len(prefix):-len(suffix)], msgs, origin)
             for t, msgs in by_topic.items()}
    return Recording(path=path, rig=rig, views=views, complete=contents.complete)
