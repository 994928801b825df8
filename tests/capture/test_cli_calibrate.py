"""`demodiffusion calibrate board|intrinsics|rig` on synthetic ground truth, and its bad-input messages."""
from __future__ import annotations

import json
import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

from app.cli import main
from demodiffusion_core.capture.charuco import BoardViewRenderer
from demodiffusion_core.capture.rig import Camera, load_rig
from tests.capture.test_calibration import (
    BOARD,
    K_TRUE,
    RIG_BOARD,
    SIZE,
    board_world_poses,
    intrinsics_poses,
    rig_truth,
    rotation_deg,
)

BOARD_ARGS = ["--squares", "7x5", "--square-size", "0.04", "--marker-size", "0.03", "--dictionary", "DICT_5X5_100"]
RIG_ARGS = ["--squares", "6x5", "--square-size", "0.05", "--marker-size", "0.0375", "--dictionary", "DICT_4X4_50"]


def run_json(capsys, *args: str) -> dict:
    assert main(list(args)) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def run_error(capsys, *args: str) -> str:
    assert main(list(args)) == 2
    err = capsys.readouterr().err
    return err.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def intrinsics_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("intr")
    r = BoardViewRenderer(BOARD, K_TRUE, None, SIZE)
    images = [r.render(T) for T in intrinsics_poses(BOARD, 12, seed=3)]
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"view{i:02d}.png"), img)
    return folder, images


@pytest.fixture(scope="module")
def rig_dir(tmp_path_factory):
    """DIR/<camera>/<view>.png from four pinhole cameras (true intrinsics also written as JSON)."""
    folder = tmp_path_factory.mktemp("rig")
    truth = [Camera(c.name, c.width, c.height, c.K, np.zeros(5), c.T_world_cam) for c in rig_truth()]
    boards = board_world_poses(RIG_BOARD, 8, seed=11)
    for cam in truth:
        (folder / "images" / cam.name).mkdir(parents=True)
        r = BoardViewRenderer(RIG_BOARD, cam.K, None, SIZE, supersample=3)
        for j, T in enumerate(boards):
            cv2.imwrite(str(folder / "images" / cam.name / f"{j:03d}.png"), r.render(cam.T_cam_world @ T))
        (folder / f"{cam.name}.json").write_text(json.dumps({"K": cam.K.tolist(), "dist": [0.0] * 5}))
    return folder, truth, boards


def test_board_pdf_and_png(capsys, tmp_path) -> None:
    r = run_json(capsys, "calibrate", "board", "--out", str(tmp_path / "b.pdf"), *BOARD_ARGS, "--margin", "0.01", "--json")
    assert r["out"] == str(tmp_path / "b.pdf") and r["board_size_mm"] == pytest.approx([280, 200])
    box = re.search(rb"/MediaBox \[ ([\d.\s]+) \]", (tmp_path / "b.pdf").read_bytes()).group(1).split()
    assert [float(v) for v in box[2:]] == pytest.approx([v / 25.4 * 72 for v in r["page_size_mm"]], abs=1e-3)
    assert r["page_size_mm"][0] == pytest.approx(300.0)
    r = run_json(capsys, "calibrate", "board", "--out", str(tmp_path / "b.png"), *BOARD_ARGS, "--dpi", "200", "--json")
    assert r["dpi"] == 200 and r["pixels"] == list(cv2.imread(str(tmp_path / "b.png")).shape[1::-1])


def test_intrinsics_from_images(capsys, intrinsics_dir, tmp_path) -> None:
    folder, _ = intrinsics_dir
    out = tmp_path / "intr.json"
    r = run_json(capsys, "calibrate", "intrinsics", "--images", str(folder), *BOARD_ARGS, "--out", str(out), "--json")
    K = np.array(r["K"])
    assert abs(K[0, 0] / K_TRUE[0, 0] - 1) < 0.005 and abs(K[1, 1] / K_TRUE[1, 1] - 1) < 0.005
    assert r["rms_px"] < 0.5 and len(r["dist"]) == 5
    assert r["views_used"] == 12 and r["views_rejected"] == [] and r["images"] == 12
    assert isinstance(r["warnings"], list) and "seconds" in r
    assert json.loads(out.read_text())["K"] == r["K"]


def test_intrinsics_from_video(capsys, intrinsics_dir, tmp_path) -> None:
    _, images = intrinsics_dir
    path = tmp_path / "board.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10, SIZE)  # lossless
    assert writer.isOpened()
    for img in images:
        for _ in range(3):  # each view held for 3 frames
            writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    writer.release()
    r = run_json(capsys, "calibrate", "intrinsics", "--video", str(path), "--every", "3", *BOARD_ARGS, "--json")
    assert r["images"] == 12 and r["views_used"] == 12 and r["source"] == {"video": str(path), "every": 3}
    assert abs(r["K"][0][0] / K_TRUE[0, 0] - 1) < 0.005 and r["rms_px"] < 0.5


def test_rig(capsys, rig_dir, tmp_path) -> None:
    folder, truth, boards = rig_dir
    pose = tmp_path / "board_pose.json"
    pose.write_text(json.dumps({"T_world_board": boards[3].tolist(), "view": "003"}))
    intr = [a for c in truth for a in ("--intrinsics", f"{c.name}={folder / (c.name + '.json')}")]
    out, report = tmp_path / "rig.json", tmp_path / "report.json"
    r = run_json(capsys, "calibrate", "rig", "--images", str(folder / "images"), *RIG_ARGS, "--board-pose", str(pose),
                 *intr, "--out", str(out), "--report", str(report), "--json")
    assert r["cameras"] == ["cam0", "cam1", "cam2", "cam3"] and r["out"] == str(out)
    assert r["rms_px"] < 0.5 and r["reference_view"] == "003" and r["views_used"] == 8
    assert set(r["per_camera"]) == set(r["cameras"]) and all(v["rms_px"] < 0.5 for v in r["per_camera"].values())
    rig = load_rig(out)
    for cam in truth:
        got = rig.camera(cam.name)
        assert np.linalg.norm(got.center - cam.center) < 0.002
        assert rotation_deg(got.T_world_cam[:3, :3], cam.T_world_cam[:3, :3]) < 0.2
    full = json.loads(report.read_text())
    assert full["rig"] == rig.to_dict() and len(full["per_view"]) == 32
    # The same pose as 16 numbers on the command line, with --reference-view.
    r2 = run_json(capsys, "calibrate", "rig", "--images", str(folder / "images"), *RIG_ARGS,
                  "--board-pose", *[f"{v:.17g}" for v in boards[3].ravel()], "--reference-view", "003",
                  *intr, "--out", str(tmp_path / "rig2.json"), "--json")
    assert r2["rms_px"] == pytest.approx(r["rms_px"], rel=1e-6)


def test_bad_input_messages(capsys, intrinsics_dir, rig_dir, tmp_path) -> None:
    folder, images = intrinsics_dir
    # A corrupt image file is named.
    bad = tmp_path / "corrupt"
    bad.mkdir()
    for i in range(4):
        cv2.imwrite(str(bad / f"v{i}.png"), images[i])
    (bad / "v9.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 20)
    err = run_error(capsys, "calibrate", "intrinsics", "--images", str(bad), *BOARD_ARGS, "--json")
    assert "v9.png: cannot be decoded as an image" in err
    # No board in any image: the images are named.
    blank = tmp_path / "blank"
    blank.mkdir()
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(blank / name), np.full((480, 640), 100, np.uint8))
    err = run_error(capsys, "calibrate", "intrinsics", "--images", str(blank), *BOARD_ARGS)
    assert "found in any of the 2 images (a, b)" in err
    # The wrong dictionary for these images finds no board either; an unknown one is refused up front.
    err = run_error(capsys, "calibrate", "intrinsics", "--images", str(folder), "--squares", "7x5",
                    "--square-size", "0.04", "--marker-size", "0.03", "--dictionary", "DICT_4X4_50")
    assert "no ChArUco 7x5" in err and "--dictionary" in err
    err = run_error(capsys, "calibrate", "intrinsics", "--images", str(folder), "--dictionary", "DICT_5X5_9")
    assert "'DICT_5X5_9' is not an ArUco dictionary" in err
    # Too few views.
    few = tmp_path / "few"
    few.mkdir()
    for i in range(3):
        cv2.imwrite(str(few / f"v{i}.png"), images[i])
    assert "only 3 usable board views, need >= 4" in run_error(capsys, "calibrate", "intrinsics", "--images", str(few))
    assert "no such video file" in run_error(capsys, "calibrate", "intrinsics", "--video", str(tmp_path / "none.mp4"))
    # Rig: image names that differ between cameras.
    rigf, truth, boards = rig_dir
    mixed = tmp_path / "mixed"
    for cam in ("a", "b"):
        (mixed / cam).mkdir(parents=True)
        for j in range(3):
            cv2.imwrite(str(mixed / cam / f"{j + (cam == 'b')}.png"), images[j])
    err = run_error(capsys, "calibrate", "rig", "--images", str(mixed), "--board-pose", *["1", "0", "0", "0"] * 4,
                    "--out", str(tmp_path / "r.json"))
    assert "image names differ between cameras (a lacks ['3']; b lacks ['0'])" in err
    assert not (tmp_path / "r.json").exists()
    err = run_error(capsys, "calibrate", "rig", "--images", str(rigf / "images"), "--board-pose", "1", "2", "3",
                    "--out", str(tmp_path / "r.json"))
    assert "3 numbers, expected 16" in err
    err = run_error(capsys, "calibrate", "rig", "--images", str(rigf / "images"), *RIG_ARGS, "--board-pose",
                    *[f"{v}" for v in np.eye(4).ravel()], "--reference-view", "042", "--out", str(tmp_path / "r.json"))
    assert "'042' is not a view name" in err and not (tmp_path / "r.json").exists()


def test_help(capsys) -> None:
    """As the contracts check runs it (`calibrate intrinsics --help` through the console entry point)."""
    p = subprocess.run([sys.executable, "-m", "app.cli", "calibrate", "intrinsics", "--help"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    for flag in ("--images", "--video", "--squares", "--square-size", "--marker-size", "--dictionary", "--json"):
        assert flag in p.stdout
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "rig", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "DIR/" in out and "same name" in out and "T_world_board" in out
