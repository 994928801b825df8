"""Storage: ids and paths stay inside the data folder, writes are atomic (a failed
import leaves nothing), the index is WAL SQLite, edits are a non-destructive list,
and everything survives a restart."""
from __future__ import annotations

import hashlib
import io
import json
import sqlite3

import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.hand.io import load_release_npy
from server.errors import NotFoundError
from server.schemas import DemoEdits, DemoEditsPatch
from server.service import apply_edits
from server.storage import Storage, check_id
from tests.server.conftest import snapshot


@pytest.mark.parametrize("bad", ["", "../demo-0123456789ab", "demo-0123456789ab/..", "demo-0123456789AB", "..",
                                 "demo-0123456789ab\x00", "demo_0123456789ab", "x" * 300, "/etc/passwd",
                                 "demo-0123456789abc"])
def test_malformed_ids_are_rejected(bad) -> None:
    with pytest.raises(ValidationError, match="not a valid id"):
        check_id(bad)


def test_paths_stay_inside_the_data_dir(tmp_path) -> None:
    storage = Storage(tmp_path / "data")
    storage.open()
    try:
        folder = storage.folder("demos", "demo-0123456789ab")
        assert folder == (tmp_path / "data" / "demos" / "demo-0123456789ab").resolve()
        outside = tmp_path / "outside"
        outside.mkdir()
        (tmp_path / "data" / "demos" / "demo-aaaaaaaaaaaa").symlink_to(outside)
        with pytest.raises(ValidationError, match="outside the data folder"):
            storage.folder("demos", "demo-aaaaaaaaaaaa")
        with pytest.raises(NotFoundError):
            storage.get("demos", "demo-0123456789ab")
        mode = sqlite3.connect(tmp_path / "data" / "index.sqlite").execute("PRAGMA journal_mode").fetchone()[0]
        assert mode == "wal"
    finally:
        storage.close()


def test_failed_import_stores_nothing(service, release_bytes, monkeypatch) -> None:
    """A crash while the demo folder is written leaves neither a folder nor an index row."""
    from demodiffusion_core.demo import RobotDemo

    before = snapshot(service.storage.data_dir)

    def crash(self, path):
        raise OSError("disk full")

    monkeypatch.setattr(RobotDemo, "save", crash)
    with pytest.raises(OSError, match="disk full"):
        service.import_demo(release_bytes, "closelaptop.npy", "close_laptop")
    assert snapshot(service.storage.data_dir) == before
    assert not list((service.storage.data_dir / "demos").iterdir())


def test_leftover_incoming_folders_are_removed_on_open(tmp_path) -> None:
    storage = Storage(tmp_path / "data")
    storage.open()
    storage.incoming("demos", "demo-0123456789ab")  # a crash right after this
    storage.close()
    again = Storage(tmp_path / "data")
    again.open()
    assert list((tmp_path / "data" / "demos").iterdir()) == []
    again.close()


def test_demo_folder_contents_and_edit_list(service, release_bytes) -> None:
    info = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop", name="laptop")
    folder = service.storage.folder("demos", info.id)
    assert sorted(p.name for p in folder.iterdir()) == ["demo.json", "edits.json", "input.npy", "retargeted.npz"]
    assert hashlib.sha256((folder / "input.npy").read_bytes()).digest() == hashlib.sha256(release_bytes).digest()
    meta = json.loads((folder / "demo.json").read_text())
    assert (meta["task"], meta["source"], meta["name"]) == ("close_laptop", "release-npy", "laptop")
    assert meta["layout"]["objects"], "the demo's scene layout is stored with it"

    service.edit_demo(info.id, DemoEditsPatch(trim_start=10, nudge=(0.01, 0.0, 0.0)))
    edited = service.edit_demo(info.id, DemoEditsPatch(trim_end=20, variant="thumb-index"))
    history = json.loads((folder / "edits.json").read_text())
    assert len(history) == 3 and history[0]["edits"]["trim_start"] == 0
    assert DemoEdits.model_validate(history[-1]["edits"]) == edited.edits
    assert (edited.edits.trim_start, edited.edits.trim_end, edited.edits.variant) == (10, 20, "thumb-index")
    assert edited.frames == 282 - 30
    assert hashlib.sha256((folder / "input.npy").read_bytes()).digest() == hashlib.sha256(release_bytes).digest()
    derived = np.load(folder / "retargeted.npz")
    assert derived["tcp_poses"].shape == (252, 4, 4)


def test_apply_edits_against_the_raw_arrays(release_bytes) -> None:
    hand, _ = load_release_npy(release_bytes)

    edited = apply_edits(hand, DemoEdits(trim_start=5, trim_end=7, time_offset_s=0.2, nudge=(0.1, -0.2, 0.05)))
    hold = 3  # 0.2 s at 15 Hz
    assert edited.num_frames == 282 - 12 + hold
    raw = np.load(io.BytesIO(release_bytes))
    expected = np.concatenate([np.repeat(raw[5:6], hold, axis=0), raw[5:275]]) + [0.1, -0.2, 0.05]
    np.testing.assert_array_equal(edited.keypoints, expected)
    np.testing.assert_allclose(edited.timestamps, np.arange(edited.num_frames) / 15.0)
    with pytest.raises(ValidationError, match="at least 2 frames"):
        apply_edits(hand, DemoEdits(trim_start=200, trim_end=81))


def test_everything_survives_a_restart(make_service, release_bytes) -> None:
    service = make_service()
    info = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop")
    edited = service.edit_demo(info.id, DemoEditsPatch(trim_end=100))
    rig_info = service.add_rig(json.dumps(_rig()).encode(), name="bench rig")
    preview = service.preview(info.id, noise_level=0.3, seed=4)
    data_dir = service.storage.data_dir
    service.close()

    again = make_service(data_dir=data_dir)
    assert [d.model_dump() for d in again.list_demos()] == [edited.model_dump()]
    assert again.get_demo(info.id).frames == 182
    assert again.preview(info.id, noise_level=0.3, seed=4).refined_tcp == preview.refined_tcp
    assert again.get_rig(rig_info.id).cameras == ["cam_a"] and again.get_rig(rig_info.id).name == "bench rig"


def test_delete_removes_folder_and_row_only(service, release_bytes) -> None:
    a = service.import_demo(release_bytes, "a.npy", "close_laptop")
    b = service.import_demo(release_bytes, "b.npy", "close_laptop")
    service.delete_demo(a.id)
    assert [d.id for d in service.list_demos()] == [b.id]
    assert not service.storage.folder("demos", a.id).exists()
    with pytest.raises(NotFoundError):
        service.preview(a.id)
    with pytest.raises(NotFoundError):
        service.delete_demo(a.id)


def _rig() -> dict:
    K = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
    T = np.eye(4)
    T[:3, 3] = [1.0, 0.0, 0.5]
    return {"world": "robot_base", "cameras": [{"name": "cam_a", "width": 640, "height": 480, "K": K,
                                                "dist": [0.0] * 5, "T_world_cam": T.tolist()}]}
