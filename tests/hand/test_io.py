"""Release import (.npy) and our own .npz format, against the authors' real demo."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from demodiffusion_core.errors import DemoFormatError
from demodiffusion_core.hand.io import (
    NPZ_KEYS,
    LoadReport,
    load_hand_trajectory,
    load_npz,
    load_release_npy,
    save_npz,
)
from demodiffusion_core.types import HandTrajectory
from tests.conftest import REAL_DEMO_FRAMES

RELEASE_NAME = "righthand_3d_keypoints.npy"


@pytest.fixture(scope="module")
def real_array(real_demo_path: Path) -> np.ndarray:
    return np.load(real_demo_path, allow_pickle=False)


def _write_npy(folder: Path, arr: np.ndarray, name: str = RELEASE_NAME) -> Path:
    path = folder / name
    np.save(path, arr)
    return path


def _npy_bytes(arr: np.ndarray, folder: Path) -> bytes:
    return _write_npy(folder, arr, "tmp.npy").read_bytes()


# --- the real file -------------------------------------------------------------------

def test_bundled_demo_is_byte_identical_to_shared(shared_demo_path: Path, bundled_demo_path: Path):
    assert bundled_demo_path.is_file()
    assert bundled_demo_path.read_bytes() == shared_demo_path.read_bytes()


def test_real_demo_is_what_the_release_readme_says(real_array: np.ndarray):
    assert real_array.dtype == np.float64
    assert real_array.shape == (REAL_DEMO_FRAMES, 21, 3)


def test_load_release_real_file(real_demo_path: Path, real_array: np.ndarray):
    traj, report = load_release_npy(real_demo_path)
    assert isinstance(traj, HandTrajectory)
    assert traj.num_frames == REAL_DEMO_FRAMES == 282
    assert traj.rate_hz == 15.0
    assert traj.handedness == "right"
    assert traj.valid.all()
    assert report == LoadReport(invalid_keypoints=0, invalid_frames=())
    np.testing.assert_array_equal(traj.keypoints, real_array)
    np.testing.assert_allclose(traj.timestamps, np.arange(282) / 15.0)
    np.testing.assert_array_equal(traj.confidence, np.ones((282, 21)))


def test_load_release_handedness_from_file_name(tmp_path: Path, real_array: np.ndarray):
    left = _write_npy(tmp_path, real_array, "lefthand_3d_keypoints.npy")
    assert load_release_npy(left)[0].handedness == "left"
    right = _write_npy(tmp_path, real_array, "righthand_3d_keypoints.npy")
    assert load_release_npy(str(right))[0].handedness == "right"  # a str path works too
    # an explicit argument overrides the name
    assert load_release_npy(left, handedness="right")[0].handedness == "right"


def test_load_release_rate_argument(real_demo_path: Path):
    traj, _ = load_release_npy(real_demo_path, rate_hz=30.0)
    assert traj.rate_hz == 30.0
    np.testing.assert_allclose(traj.timestamps[-1], 281 / 30.0)


def test_load_release_nan_entries_become_invalid_and_are_reported(tmp_path: Path, real_array: np.ndarray):
    arr = real_array.copy()
    arr[5, 3] = np.nan           # a whole keypoint
    arr[5, 4, 2] = np.nan        # one coordinate only: the keypoint is still invalid
    arr[100, 0, 0] = np.nan
    arr[281, 20] = np.nan        # last frame
    traj, report = load_release_npy(_write_npy(tmp_path, arr))
    expected_invalid = {(5, 3), (5, 4), (100, 0), (281, 20)}
    assert {tuple(ij) for ij in np.argwhere(~traj.valid)} == expected_invalid
    assert report.invalid_keypoints == 4
    assert report.invalid_frames == (5, 100, 281)
    for t, j in expected_invalid:
        assert np.isnan(traj.keypoints[t, j]).all()  # all three coordinates NaN
        assert traj.confidence[t, j] == 0.0
    # never zero: the invalid entries hold no number at all, the others are untouched
    assert not np.any(traj.keypoints[~traj.valid] == 0.0)
    assert np.count_nonzero(np.isnan(traj.keypoints)) == 4 * 3
    mask = traj.valid
    np.testing.assert_array_equal(traj.keypoints[mask], real_array[mask])


def test_load_release_from_bytes(real_demo_path: Path, real_array: np.ndarray):
    traj, report = load_release_npy(real_demo_path.read_bytes())
    assert traj.num_frames == 282
    assert traj.handedness == "right"
    assert traj.rate_hz == 15.0
    assert report.invalid_keypoints == 0
    np.testing.assert_array_equal(traj.keypoints, real_array)


def test_load_release_from_bytes_with_nan(tmp_path: Path, real_array: np.ndarray):
    arr = real_array.copy()
    arr[7:9, 12] = np.nan
    traj, report = load_release_npy(_npy_bytes(arr, tmp_path), handedness="left")
    assert traj.handedness == "left"
    assert report == LoadReport(invalid_keypoints=2, invalid_frames=(7, 8))


def test_load_release_accepts_float32(tmp_path: Path, real_array: np.ndarray):
    traj, _ = load_release_npy(_write_npy(tmp_path, real_array.astype(np.float32)))
    assert traj.keypoints.dtype == np.float64
    np.testing.assert_allclose(traj.keypoints, real_array, atol=1e-6)


# --- bad release files ---------------------------------------------------------------

@pytest.mark.parametrize("shape", [(10, 20, 3), (10, 21), (10, 21, 2), (21, 3), (10, 21, 3, 1)])
def test_load_release_wrong_shape(tmp_path: Path, shape):
    path = _write_npy(tmp_path, np.ones(shape))
    with pytest.raises(DemoFormatError, match=r"shape") as exc:
        load_release_npy(path)
    assert str(shape).replace(" ", "") in str(exc.value).replace(" ", "")


@pytest.mark.parametrize("value", [np.inf, -np.inf])
def test_load_release_inf(tmp_path: Path, real_array: np.ndarray, value):
    arr = real_array.copy()
    arr[17, 9, 1] = value
    with pytest.raises(DemoFormatError, match=r"infinite.*frame 17 keypoint 9"):
        load_release_npy(_write_npy(tmp_path, arr))


def test_load_release_empty_file(tmp_path: Path):
    path = tmp_path / RELEASE_NAME
    path.write_bytes(b"")
    with pytest.raises(DemoFormatError, match="empty"):
        load_release_npy(path)


def test_load_release_empty_bytes():
    with pytest.raises(DemoFormatError, match="empty"):
        load_release_npy(b"")


def test_load_release_random_bytes(tmp_path: Path):
    data = np.random.default_rng(1).bytes(4096)
    assert not data.startswith((b"\x93NUMPY", b"PK"))
    path = tmp_path / RELEASE_NAME
    path.write_bytes(data)
    with pytest.raises(DemoFormatError, match="not a readable .npy"):
        load_release_npy(path)
    with pytest.raises(DemoFormatError, match="not a readable .npy"):
        load_release_npy(data)


def test_load_release_text_file(tmp_path: Path):
    path = tmp_path / RELEASE_NAME
    path.write_text("frame,x,y,z\n0,0.1,0.2,0.3\n")
    with pytest.raises(DemoFormatError, match="not a readable .npy"):
        load_release_npy(path)


def test_load_release_truncated_npy(tmp_path: Path, real_demo_path: Path):
    data = real_demo_path.read_bytes()[:1000]
    with pytest.raises(DemoFormatError):
        load_release_npy(data)


def test_load_release_pickled_object_array(tmp_path: Path):
    arr = np.empty((2, 21, 3), dtype=object)
    path = tmp_path / RELEASE_NAME
    np.save(path, arr, allow_pickle=True)
    with pytest.raises(DemoFormatError):
        load_release_npy(path)


def test_load_release_string_array(tmp_path: Path):
    with pytest.raises(DemoFormatError, match="dtype"):
        load_release_npy(_write_npy(tmp_path, np.full((4, 21, 3), "a")))


def test_load_release_zero_frames(tmp_path: Path):
    with pytest.raises(DemoFormatError, match="0 frames"):
        load_release_npy(_write_npy(tmp_path, np.zeros((0, 21, 3))))


def test_load_release_all_nan(tmp_path: Path):
    with pytest.raises(DemoFormatError, match="every keypoint is invalid"):
        load_release_npy(_write_npy(tmp_path, np.full((5, 21, 3), np.nan)))


def test_load_release_missing_path(tmp_path: Path):
    path = tmp_path / "nowhere" / RELEASE_NAME
    with pytest.raises(DemoFormatError, match="no such file") as exc:
        load_release_npy(path)
    assert str(path) in str(exc.value)


def test_load_release_directory(tmp_path: Path):
    folder = tmp_path / "a_folder.npy"
    folder.mkdir()
    with pytest.raises(DemoFormatError) as exc:
        load_release_npy(folder)
    msg = str(exc.value).lower()
    assert "directory" in msg or "folder" in msg


def test_load_release_label_used_in_messages():
    with pytest.raises(DemoFormatError, match="^my_upload.npy: empty"):
        load_release_npy(b"", label="my_upload.npy")
    with pytest.raises(DemoFormatError, match="^upload: "):
        load_release_npy(b"hello")


# --- our .npz ------------------------------------------------------------------------

def _synthetic_traj() -> HandTrajectory:
    rng = np.random.default_rng(7)
    n = 25
    kp = rng.uniform(0.1, 0.7, size=(n, 21, 3))
    valid = rng.random((n, 21)) > 0.2
    valid[0, 0] = True
    conf = rng.uniform(0.0, 1.0, size=(n, 21))
    conf[~valid] = 0.0
    ts = np.cumsum(rng.uniform(0.02, 0.05, size=n))  # non-uniform on purpose
    return HandTrajectory(kp, valid, ts, rate_hz=30.0, handedness="left", confidence=conf)


def test_npz_round_trip(tmp_path: Path):
    traj = _synthetic_traj()
    path = save_npz(traj, tmp_path / "demo.npz")
    assert path == tmp_path / "demo.npz" and path.is_file()
    back, report = load_npz(path)
    np.testing.assert_array_equal(back.keypoints, traj.keypoints)  # NaN positions equal too
    assert np.isnan(back.keypoints[~traj.valid]).all()
    assert np.isfinite(back.keypoints[traj.valid]).all()
    np.testing.assert_array_equal(back.valid, traj.valid)
    assert back.valid.dtype == bool
    np.testing.assert_array_equal(back.timestamps, traj.timestamps)
    assert back.rate_hz == 30.0 and isinstance(back.rate_hz, float)
    assert back.handedness == "left" and isinstance(back.handedness, str)
    np.testing.assert_array_equal(back.confidence, traj.confidence)
    invalid = ~traj.valid
    assert report.invalid_keypoints == int(invalid.sum())
    assert report.invalid_frames == tuple(int(i) for i in np.flatnonzero(invalid.any(axis=1)))


def test_npz_round_trip_real_demo_and_bytes(tmp_path: Path, real_demo_path: Path):
    traj, _ = load_release_npy(real_demo_path)
    path = save_npz(traj, tmp_path / "sub" / "real.npz")  # missing folders are created
    back, _ = load_npz(path.read_bytes())
    np.testing.assert_array_equal(back.keypoints, traj.keypoints)
    assert back.handedness == "right" and back.rate_hz == 15.0


def test_npz_file_has_documented_keys(tmp_path: Path):
    path = save_npz(_synthetic_traj(), tmp_path / "demo.npz")
    with np.load(path, allow_pickle=False) as data:
        assert set(NPZ_KEYS) <= set(data.files)
        assert data["keypoints"].shape == (25, 21, 3)
        assert data["valid"].dtype == bool


def _write_npz_without(path: Path, traj: HandTrajectory, missing: str) -> None:
    fields = dict(
        keypoints=traj.keypoints, valid=traj.valid, timestamps=traj.timestamps,
        rate_hz=np.float64(traj.rate_hz), handedness=np.str_(traj.handedness),
    )
    del fields[missing]
    np.savez(path, **fields)


@pytest.mark.parametrize("missing", NPZ_KEYS)
def test_npz_missing_key(tmp_path: Path, missing: str):
    path = tmp_path / "demo.npz"
    _write_npz_without(path, _synthetic_traj(), missing)
    with pytest.raises(DemoFormatError, match=f"missing key.*{missing}"):
        load_npz(path)


def test_npz_without_confidence_defaults_to_valid(tmp_path: Path):
    traj = _synthetic_traj()
    path = tmp_path / "demo.npz"
    np.savez(path, keypoints=traj.keypoints, valid=traj.valid, timestamps=traj.timestamps,
             rate_hz=np.float64(30.0), handedness=np.str_("right"))
    back, _ = load_npz(path)
    np.testing.assert_array_equal(back.confidence, traj.valid.astype(float))


def test_npz_bad_contents(tmp_path: Path):
    traj = _synthetic_traj()
    path = tmp_path / "demo.npz"
    np.savez(path, keypoints=traj.keypoints[:, :20], valid=traj.valid, timestamps=traj.timestamps,
             rate_hz=np.float64(30.0), handedness=np.str_("right"))
    with pytest.raises(DemoFormatError, match="keypoints shape"):
        load_npz(path)
    np.savez(path, keypoints=traj.keypoints, valid=traj.valid, timestamps=traj.timestamps[::-1],
             rate_hz=np.float64(30.0), handedness=np.str_("right"))
    with pytest.raises(DemoFormatError, match="timestamps"):
        load_npz(path)
    np.savez(path, keypoints=traj.keypoints, valid=traj.valid, timestamps=traj.timestamps,
             rate_hz=np.float64(30.0), handedness=np.str_("both"))
    with pytest.raises(DemoFormatError, match="handedness"):
        load_npz(path)
    np.savez(path, keypoints=np.full((3, 21, 3), np.nan), valid=np.zeros((3, 21), bool),
             timestamps=np.arange(3.0), rate_hz=np.float64(30.0), handedness=np.str_("right"))
    with pytest.raises(DemoFormatError, match="every keypoint is invalid"):
        load_npz(path)


def test_npz_not_an_archive(tmp_path: Path, real_demo_path: Path):
    with pytest.raises(DemoFormatError, match="plain .npy"):
        load_npz(real_demo_path)
    with pytest.raises(DemoFormatError):
        load_npz(b"")
    with pytest.raises(DemoFormatError):
        load_npz(np.random.default_rng(2).bytes(512))
    with pytest.raises(DemoFormatError, match="no such file"):
        load_npz(tmp_path / "missing.npz")


def test_npz_save_is_atomic_no_temp_files_left(tmp_path: Path):
    traj = _synthetic_traj()
    save_npz(traj, tmp_path / "demo.npz")
    save_npz(traj.replace(handedness="right"), tmp_path / "demo.npz")  # overwrite
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo.npz"]
    assert load_npz(tmp_path / "demo.npz")[0].handedness == "right"


def test_npz_failing_write_leaves_existing_file_intact(tmp_path: Path, monkeypatch):
    target = tmp_path / "demo.npz"
    save_npz(_synthetic_traj(), target)
    before = target.read_bytes()
    real_savez = np.savez

    def half_write_then_fail(file, *args, **kwargs):
        # write something real into the temp file, then crash mid-way
        real_savez(file, *args, **kwargs)
        file.write(b"garbage")
        raise OSError("disk full (simulated)")

    other = HandTrajectory.from_keypoints(np.ones((3, 21, 3)), rate_hz=15.0)
    monkeypatch.setattr(np, "savez", half_write_then_fail)
    with pytest.raises(OSError, match="disk full"):
        save_npz(other, target)
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo.npz"]  # temp file removed
    monkeypatch.undo()
    assert load_npz(target)[0].num_frames == 25


def test_npz_failing_first_write_leaves_nothing(tmp_path: Path, monkeypatch):
    def fail(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(np, "savez", fail)
    with pytest.raises(RuntimeError):
        save_npz(_synthetic_traj(), tmp_path / "new.npz")
    assert list(tmp_path.iterdir()) == []


# --- load_hand_trajectory picks the format by content --------------------------------

def test_load_hand_trajectory_release(real_demo_path: Path):
    traj, report = load_hand_trajectory(real_demo_path)
    assert traj.num_frames == 282 and traj.handedness == "right" and traj.rate_hz == 15.0
    assert report.invalid_keypoints == 0


def test_load_hand_trajectory_by_content_not_extension(tmp_path: Path, real_array: np.ndarray):
    traj = _synthetic_traj()
    npz_named_npy = tmp_path / "lefthand.npy"
    save_npz(traj, npz_named_npy)
    back, _ = load_hand_trajectory(npz_named_npy)
    assert back.rate_hz == 30.0  # came from the archive, not the release default
    np.testing.assert_array_equal(back.timestamps, traj.timestamps)

    npy_named_npz = tmp_path / "righthand.npz"
    with open(npy_named_npz, "wb") as f:
        np.save(f, real_array)
    back, _ = load_hand_trajectory(npy_named_npz, rate_hz=10.0)
    assert back.num_frames == 282 and back.rate_hz == 10.0


def test_load_hand_trajectory_bad_paths(tmp_path: Path):
    with pytest.raises(DemoFormatError, match="no such file"):
        load_hand_trajectory(tmp_path / "missing.npy")
    with pytest.raises(DemoFormatError, match="folder"):
        load_hand_trajectory(tmp_path)
    empty = tmp_path / "empty.npy"
    empty.write_bytes(b"")
    with pytest.raises(DemoFormatError, match="empty"):
        load_hand_trajectory(empty)
    text = tmp_path / "notes.npz"
    text.write_text("PK but not really a zip")
    with pytest.raises(DemoFormatError):
        load_hand_trajectory(text)
