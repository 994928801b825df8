"""Live capture: the recorder with fake cameras (this machine has none), read back with
the mcap library's own reader; the "no cameras" path for real."""
from __future__ import annotations

import base64
import glob
import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from app.cli import main
from demodiffusion_core.capture.live import (
    CameraError,
    _import_realsense,
    image_topic,
    list_cameras,
    open_sources,
    read_recording,
    record,
)
from demodiffusion_core.capture.rig import Camera, CameraRig, save_rig
from tests.capture.stereo import DEPTH_M, stereo_hand_frames, stereo_rig

W, H = 160, 120
COLORS = {"left": (220, 40, 40), "right": (40, 220, 40), "top": (40, 40, 220)}


class FakeCamera:
    """A FrameSource that paces itself at `fps`: a uniform frame of the camera's colour
    with the frame number written in the red channel of the top-left block (or, with
    `draw`, the image `draw(frame_number)`). Frames are stamped with the host time on
    arrival, or with `device_clock` at their scheduled time, as a camera with its own
    exposure clock does (immune to this busy machine's scheduling jitter)."""

    def __init__(self, name: str, fps: float, fail_after: int | None = None, draw=None, size=(W, H),
                 device_clock: bool = False) -> None:
        self.name, self.fps, (self.width, self.height) = name, fps, size
        self.fail_after = fail_after
        self.draw = draw
        self.device_clock = device_clock
        self.count = 0
        self._next = time.monotonic()
        self._base_ns = time.time_ns()
        self.closed = False

    def _stamp(self) -> int:
        return self._base_ns + round(self.count * 1e9 / self.fps) if self.device_clock else time.time_ns()

    def read(self):
        if self.fail_after is not None and self.count >= self.fail_after:
            time.sleep(0.001)
            return None
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        self._next += 1.0 / self.fps
        if self.draw is not None:
            stamp = self._stamp()
            self.count += 1
            return self.draw(self.count - 1), stamp
        img = np.empty((H, W, 3), np.uint8)
        img[:] = COLORS[self.name]
        img[:40, :40, 0] = (self.count * 10) % 256
        stamp = self._stamp()
        self.count += 1
        return img, stamp

    def close(self) -> None:
        self.closed = True


def _rig(names=("left", "right", "top"), size=(W, H)) -> CameraRig:
    cams = []
    for i, n in enumerate(names):
        T = np.eye(4)
        T[:3, 3] = [0.3 * i, 0.0, 1.0]
        K = [[100.0, 0, (size[0] - 1) / 2], [0, 100.0, (size[1] - 1) / 2], [0, 0, 1]]
        cams.append(Camera(n, size[0], size[1], K, np.zeros(5), T, serial=f"SN{i}"))
    return CameraRig(tuple(cams))


def _read_back(path: Path) -> tuple[dict, list, dict, dict]:
    """Messages by topic (with log times), attachments, metadata and schemas, via mcap's reader."""
    topics: dict[str, list] = {}
    schemas = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            schemas[channel.topic] = schema.name
            topics.setdefault(channel.topic, []).append((message.log_time, message.sequence, json.loads(message.data)))
        attachments = list(reader.iter_attachments())
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return topics, attachments, metadata, schemas


def test_record_three_cameras_to_mcap(tmp_path: Path) -> None:
    rig = _rig()
    sources = [FakeCamera("left", 30), FakeCamera("right", 30), FakeCamera("top", 15)]
    calls = []
    report = record(sources, tmp_path / "rec.mcap", 0.8, rig=rig, progress=lambda f, m: calls.append(f))
    topics, attachments, metadata, schemas = _read_back(tmp_path / "rec.mcap")
    # one CompressedImage channel per camera, every frame there, JPEG of the right colour
    for s in sources:
        msgs = topics[image_topic(s.name)]
        assert schemas[image_topic(s.name)] == "foxglove.CompressedImage"
        assert len(msgs) == report.cameras[s.name]["frames"] == s.count
        assert [m[1] for m in msgs] == list(range(len(msgs)))
        for k in (0, len(msgs) - 1):
            log_time, _, data = msgs[k]
            assert data["format"] == "jpeg" and data["frame_id"] == s.name
            assert data["timestamp"]["sec"] * 10**9 + data["timestamp"]["nsec"] == log_time
            img = cv2.imdecode(np.frombuffer(base64.b64decode(data["data"]), np.uint8), cv2.IMREAD_COLOR)
            assert img.shape == (H, W, 3)
            rgb = img[60:, 60:, ::-1].reshape(-1, 3).mean(axis=0)
            np.testing.assert_allclose(rgb, COLORS[s.name], atol=6)
            assert abs(int(img[20, 20, 2]) - (k * 10) % 256) <= 6
    assert 0.8 * 30 * 0.6 < report.cameras["left"]["frames"] <= report.seconds * 30 + 2
    assert report.cameras["top"]["fps"] == pytest.approx(15, rel=0.15)
    # the rig is attached and its cameras' poses published
    (att,) = [a for a in attachments if a.name == "rig.json"]
    back = CameraRig.from_dict(json.loads(att.data))
    assert back.names == rig.names
    np.testing.assert_array_equal(back.camera("right").T_world_cam, rig.camera("right").T_world_cam)
    (tf,) = topics["/cameras/transforms"]
    assert [t["child_frame_id"] for t in tf[2]["transforms"]] == list(rig.names)
    assert tf[2]["transforms"][1]["translation"] == {"x": 0.3, "y": 0.0, "z": 1.0}
    # synchronized sets: at the 15 fps camera's rate, each within half its period
    sets = topics["/sync/frames"]
    assert report.sync is not None and report.synced_frames == len(sets) >= 0.8 * report.cameras["top"]["frames"]
    assert report.sync["reference"] == "top"
    times = {n: [m[0] for m in topics[image_topic(n)]] for n in rig.names}
    for _, _, s in sets:
        stamps = [times[n][seq] for n, seq in s["frames"].items()]
        assert max(stamps) - min(stamps) <= 1e9 / 15
    recording = json.loads(metadata["recording"]["cameras"])
    assert recording["left"]["frames"] == report.cameras["left"]["frames"]
    assert json.loads(metadata["rig"]["cameras"]) == list(rig.names)
    assert calls[-1] == 1.0
    assert not any(s.closed for s in sources)  # the caller closes what it opened


def test_record_reports_a_failing_camera_and_rejects_bad_input(tmp_path: Path) -> None:
    sources = [FakeCamera("left", 30), FakeCamera("right", 30, fail_after=0)]
    report = record(sources, tmp_path / "a.mcap", 0.3, rig=_rig(("left", "right")), max_consecutive_failures=5)
    assert report.cameras["right"]["frames"] == 0 and report.cameras["right"]["read_failures"] == 5
    assert report.sync is None and "no frame" in report.sync_error
    assert any("right: recorded no frame" in n for n in report.notes)
    topics, *_ = _read_back(tmp_path / "a.mcap")
    assert len(topics[image_topic("left")]) == report.cameras["left"]["frames"] > 0

    with pytest.raises(CameraError, match="delivers 160x120 but the rig calibrated it at 640x480"):
        record([FakeCamera("left", 30)], tmp_path / "b.mcap", 0.1, rig=_rig(("left",), size=(640, 480)))
    with pytest.raises(Exception, match="already exists"):
        record([FakeCamera("left", 30)], tmp_path / "a.mcap", 0.1)
    with pytest.raises(CameraError, match="no cameras found"):
        record([], tmp_path / "c.mcap", 0.1)


HAS_VIDEO_DEVICES = bool(glob.glob("/dev/video*"))


@pytest.mark.skipif(HAS_VIDEO_DEVICES, reason="this machine has video devices")
def test_no_cameras_is_said_clearly(tmp_path: Path, capsys) -> None:
    rs = _import_realsense()
    if rs is not None and len(rs.context().query_devices()):
        pytest.skip("a RealSense is connected")
    start = time.perf_counter()
    assert list_cameras() == []
    assert time.perf_counter() - start < 5.0
    with pytest.raises(CameraError, match=r"no cameras found \(probed /dev/video0\.\.9"):
        open_sources(_rig())
    assert main(["capture", "list", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["cameras"] == [] and out["message"].startswith("no cameras found (probed /dev/video0..9")
    rig_path = save_rig(_rig(), tmp_path / "rig.json")
    assert main(["capture", "record", "--rig", str(rig_path), "--out", str(tmp_path / "r.mcap"), "--seconds", "1",
                 "--json"]) == 2
    err = capsys.readouterr().err
    assert "no cameras found (probed /dev/video0..9" in err
    assert not (tmp_path / "r.mcap").exists()


def test_a_recording_reads_back_and_processes_like_videos(tmp_path: Path, capsys) -> None:
    """Record a drawn hand with two fake parallel cameras (0.8 m apart, f = 600 px, the
    hand 160 px apart in the two images: depth f B / d = 3.0 m), then run process-demo
    on the recording with MediaPipe: the rig comes from the file, the views sync by
    their capture times."""
    rig = stereo_rig()
    views = stereo_hand_frames(12)  # drawn ahead: cheap reads
    sources = [FakeCamera(name, 15, size=(640, 480), device_clock=True, draw=lambda i, im=images: im[i % len(im)])
               for name, images in views.items()]
    report = record(sources, tmp_path / "rec.mcap", 0.6, rig=rig)
    back = read_recording(tmp_path / "rec.mcap")
    assert back.complete and back.rig.names == ("c0", "c1")
    for s in sources:
        view = back.views[s.name]
        assert view.info.frame_count == report.cameras[s.name]["frames"] == s.count
        frames = list(view.frames())
        assert len(frames) == s.count and frames[0].shape == (480, 640, 3)
        ts, _ = view.timestamps()
        assert 0 <= ts[0] < 0.2 and np.all(np.diff(ts) > 0)
    assert main(["process-demo", "--recording", str(tmp_path / "rec.mcap"), "--out", str(tmp_path / "out"),
                 "--no-filter", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] >= min(s.count for s in sources) - 1
    assert all(v["frames_with_hand"] == v["frames"] for v in result["views"].values())
    from demodiffusion_core.hand.io import load_npz

    traj, _ = load_npz(result["hand"])
    depth = traj.keypoints[..., 2][traj.valid]
    assert np.median(depth) == pytest.approx(DEPTH_M, rel=0.03)

    (tmp_path / "junk.mcap").write_bytes(b"not mcap")
    assert main(["process-demo", "--recording", str(tmp_path / "junk.mcap"), "--out", str(tmp_path / "o2")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
