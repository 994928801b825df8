"""Video reading (OpenCV) and synchronization of views by timestamp."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from demodiffusion_core.capture.video import SyncError, VideoError, VideoReader, read_video, synchronize
from demodiffusion_core.errors import ValidationError


def _write(path: Path, n: int, fps: float = 15.0, fourcc: str = "MJPG", size: tuple[int, int] = (64, 48)) -> Path:
    """Frame i: red = 8 i, green = 200, blue = 30 (BGR order for the writer)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    assert writer.isOpened(), f"this OpenCV build cannot write {fourcc}"
    for i in range(n):
        frame = np.empty((size[1], size[0], 3), np.uint8)
        frame[:] = (30, 200, 8 * i)
        writer.write(frame)
    writer.release()
    return path


@pytest.mark.parametrize("name,fourcc", [("v.avi", "MJPG"), ("v.mp4", "mp4v")])
def test_read_video_frames_are_rgb_with_container_timestamps(tmp_path: Path, name: str, fourcc: str) -> None:
    path = _write(tmp_path / name, 20, fps=15.0, fourcc=fourcc)
    frames, ts, info = read_video(path)
    assert frames.shape == (20, 48, 64, 3) and frames.dtype == np.uint8
    assert (info.width, info.height, info.fps, info.frame_count) == (64, 48, 15.0, 20)
    np.testing.assert_allclose(ts, np.arange(20) / 15.0, atol=1e-6)
    mean = frames.reshape(20, -1, 3).mean(axis=1)
    np.testing.assert_allclose(mean[:, 0], 8 * np.arange(20), atol=6)  # red first: RGB
    np.testing.assert_allclose(mean[:, 1], 200, atol=6)
    np.testing.assert_allclose(mean[:, 2], 30, atol=6)


def test_stepping_without_decoding_gives_the_same_timestamps(tmp_path: Path) -> None:
    path = _write(tmp_path / "v.avi", 12)
    with VideoReader(path) as r:
        assert list(r.frames(decode=False)) == [None] * 12
        ts, source = r.timestamps()
        with pytest.raises(VideoError, match="only once"):
            next(r.frames())
    assert source == "container"
    np.testing.assert_allclose(ts, read_video(path)[1])


def test_unreadable_videos_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(VideoError, match="no such video"):
        VideoReader(tmp_path / "missing.mp4")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(VideoError, match="empty file"):
        VideoReader(tmp_path / "empty.mp4")
    with pytest.raises(VideoError, match="is a folder"):
        VideoReader(tmp_path)
    (tmp_path / "junk.mp4").write_bytes(b"not a video at all" * 200)
    with pytest.raises(VideoError, match="junk.mp4: OpenCV cannot open it"):
        VideoReader(tmp_path / "junk.mp4")
    good = _write(tmp_path / "cut.mp4", 20, fourcc="mp4v").read_bytes()
    (tmp_path / "cut.mp4").write_bytes(good[: len(good) // 2])  # the mp4 index (moov) is at the end
    with pytest.raises(VideoError, match="cut.mp4"):
        read_video(tmp_path / "cut.mp4")


def test_truncated_avi_is_read_to_its_last_good_frame_and_reported(tmp_path: Path) -> None:
    good = _write(tmp_path / "full.avi", 30).read_bytes()
    (tmp_path / "cut.avi").write_bytes(good[: len(good) // 2])
    with VideoReader(tmp_path / "cut.avi") as r:
        n = sum(1 for _ in r.frames())
    assert 0 < n < 30
    assert r.notes and f"read {n} of the 30 frames" in r.notes[0]


def test_sync_identical_timelines_is_the_identity() -> None:
    t = np.arange(50) / 15.0
    result = synchronize({"a": t, "b": t + 0.004, "c": t - 0.003})
    assert result.identity and result.num_frames == 50
    assert result.max_offset_s == pytest.approx(0.007)
    for v in "abc":
        np.testing.assert_array_equal(result.indices[v], np.arange(50))


def test_sync_matches_a_faster_view_and_reports_unused_frames() -> None:
    slow = np.arange(40) / 15.0
    fast = np.arange(80) / 30.0 + 0.002
    longer = np.arange(43) / 15.0
    result = synchronize({"fast": fast, "slow": slow, "longer": longer})
    assert result.reference == "longer"  # the lowest rate, then the most frames
    np.testing.assert_array_equal(result.indices["fast"], 2 * np.arange(40))
    np.testing.assert_array_equal(result.indices["slow"], np.arange(40))
    np.testing.assert_allclose(result.timestamps, slow)
    assert result.unused == {"fast": 40, "slow": 0, "longer": 3}
    assert result.reference_unmatched == 3
    assert not result.identity
    assert result.summary()["views"]["longer"] == {"frames": 43, "used": 40, "unused": 3}


def test_sync_drops_a_missing_frame_and_rejects_too_many() -> None:
    t = np.arange(60) / 15.0
    gap = np.delete(t, [10, 11])  # a camera skipped two frames
    result = synchronize({"a": t, "b": gap})
    assert result.num_frames == 58
    assert result.reference_unmatched == 2
    assert 10 not in result.indices["a"] and 11 not in result.indices["a"]
    np.testing.assert_allclose(t[result.indices["a"]], gap[result.indices["b"]])
    with pytest.raises(SyncError, match=r"views disagree: 2 of the 60 frames of 'a' have no frame.*'b' skipped 2 frames"):
        synchronize({"a": t, "b": gap}, max_drop_fraction=0.02)
    # the view with gaps is caught even when it is the only one at the lowest rate
    fast = np.arange(120) / 30.0
    with pytest.raises(SyncError, match=r"'b' skipped 2 frames"):
        synchronize({"fast": fast, "b": gap}, max_drop_fraction=0.02)
    assert synchronize({"fast": fast, "b": gap}).reference == "b"


def test_sync_rejects_views_that_do_not_overlap_or_stop_early() -> None:
    t = np.arange(30) / 15.0
    with pytest.raises(SyncError) as info:
        synchronize({"a": t, "b": t[:20]})
    msg = str(info.value)
    assert "10 of the 30 frames of 'a' lie outside the common span" in msg
    assert "a: 30 frames, 0.000-1.933 s, 15.00 fps" in msg and "b: 20 frames" in msg
    with pytest.raises(SyncError, match="no common frames"):
        synchronize({"a": t, "b": t + 10.0})
    with pytest.raises(ValidationError, match="not strictly increasing"):
        synchronize({"a": t, "b": t[::-1]})
    with pytest.raises(ValidationError, match="no views"):
        synchronize({})
