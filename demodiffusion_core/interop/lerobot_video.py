"""Camera videos of a LeRobot dataset, through PyAV.

LeRobot's encoder settings are kept (AV1 by SVT-AV1, yuv420p, a keyframe every 2
frames so random access stays cheap); episodes of one camera go back to back into one
file, and an episode's frames are found by its from_timestamp, at `fps`.
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from demodiffusion_core.errors import DemoFormatError

CODEC = "libsvtav1"
PIX_FMT = "yuv420p"
GOP = 2
CRF = 30


class VideoWriter:
    """Append (N, H, W, 3) uint8 RGB frames to one mp4 at a constant frame rate."""

    def __init__(self, path: str | Path, fps: int, width: int, height: int, *, crf: int = CRF) -> None:
        import av

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(self.path), mode="w")
        self._stream = self._container.add_stream(CODEC, rate=fps, options={"g": str(GOP), "crf": str(crf)})
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, PIX_FMT
        self._stream.time_base = Fraction(1, fps)
        self.frames = 0

    def write(self, frames: np.ndarray) -> None:
        import av

        for rgb in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts = self.frames
            self.frames += 1
            for packet in self._stream.encode(frame):
                self._container.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()


def video_info(path: str | Path, fps: int) -> dict:
    """The feature "info" LeRobot records for a video (codec, size, pixel format, fps)."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return {"video.height": s.height, "video.width": s.width, "video.codec": s.codec.canonical_name,
                "video.pix_fmt": s.pix_fmt, "video.is_depth_map": False, "video.fps": fps, "video.channels": 3,
                "has_audio": bool(c.streams.audio)}


def read_frames(path: str | Path, start_s: float, count: int, fps: float) -> np.ndarray:
    """(count, H, W, 3) uint8 RGB frames from `start_s` seconds into the video."""
    import av

    if not Path(path).is_file():
        raise DemoFormatError(f"{path}: video file missing")
    first = int(round(start_s * fps))
    out = []
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        for frame in c.decode(stream):
            i = int(round(float(frame.pts * stream.time_base) * fps))
            if i < first:
                continue
            out.append(frame.to_ndarray(format="rgb24"))
            if len(out) == count:
                break
    if len(out) != count:
        raise DemoFormatError(f"{path}: {len(out)} frames from {start_s:.3f} s, expected {count}")
    return np.stack(out)
