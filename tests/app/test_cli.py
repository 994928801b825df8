"""The `demodiffusion retarget` and `bench` commands, in process and as the console script."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import main

KEYS = ["frames", "rate_hz", "gripper_closed_fraction", "degenerate_frames", "unreachable_frames",
        "ik_position_error_mm", "ik_rotation_error_deg", "seconds"]


def run_json(capsys, *args: str) -> dict:
    assert main(list(args)) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def test_retarget_json_and_npz(capsys, real_demo_path, tmp_path) -> None:
    out = tmp_path / "r.npz"
    plot = tmp_path / "r.png"
    r = run_json(capsys, "retarget", str(real_demo_path), "--json", "--out", str(out), "--plot", str(plot))
    assert all(k in r for k in KEYS)
    assert r["frames"] == 282 and r["rate_hz"] == 15.0
    assert r["unreachable_frames"] == [] and r["ik_position_error_mm"]["max"] < 1.0
    z = np.load(out)
    shapes = {"timestamps": (282,), "tcp_poses": (282, 4, 4), "opening": (282,), "closed": (282,), "q": (282, 7),
              "ik_position_error": (282,), "ik_rotation_error": (282,), "reachable": (282,)}
    assert {k: z[k].shape for k in shapes} == shapes
    assert z["closed"].dtype == bool and z["reachable"].dtype == bool
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b"\x89PNG"


def test_options_change_the_result(capsys, real_demo_path, tmp_path) -> None:
    base = tmp_path / "a.npz"
    alt = tmp_path / "b.npz"
    run_json(capsys, "retarget", str(real_demo_path), "--json", "--out", str(base))
    r = run_json(capsys, "retarget", str(real_demo_path), "--variant", "thumb-index", "--smoothing", "none",
                 "--tool-offset", "0", "0", "0.1", "--max-width", "0.2", "--close-threshold", "0.9",
                 "--out", str(alt), "--json")
    a, b = np.load(base), np.load(alt)
    assert not np.allclose(a["tcp_poses"], b["tcp_poses"])
    # a 0.2 m gripper: the real hand's thumb-index width (9-12 cm) is below 90% of it
    assert r["gripper_closed_fraction"] > 0.5


@pytest.mark.parametrize(
    "content, match",
    [
        (b"", "empty file"),
        (b"not a numpy file at all", "not a readable .npy"),
    ],
)
def test_bad_files_exit_2_with_a_message(capsys, tmp_path, content, match) -> None:
    bad = tmp_path / "bad.npy"
    bad.write_bytes(content)
    assert main(["retarget", str(bad), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and match in captured.err


def test_wrong_shape_and_nan_frames(capsys, tmp_path, real_demo_path) -> None:
    wrong = tmp_path / "wrong.npy"
    np.save(wrong, np.zeros((5, 20, 3)))
    assert main(["retarget", str(wrong)]) == 2
    assert "expected (T, 21, 3)" in capsys.readouterr().err
    kp = np.load(real_demo_path)
    kp[10:12] = np.nan  # two frames lost entirely: interpolated, not zero, not NaN
    holes = tmp_path / "holes.npy"
    np.save(holes, kp)
    r = run_json(capsys, "retarget", str(holes), "--json", "--out", str(tmp_path / "h.npz"))
    assert r["invalid_keypoints"] == 42
    assert np.all(np.isfinite(np.load(tmp_path / "h.npz")["tcp_poses"]))


def test_bad_option_values(capsys, real_demo_path) -> None:
    assert main(["retarget", str(real_demo_path), "--close-threshold", "1.5"]) == 2
    assert "close_threshold" in capsys.readouterr().err
    assert main(["retarget", str(real_demo_path), "--max-width", "-1"]) == 2
    assert "max_width" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["retarget", str(real_demo_path), "--variant", "three-fingers"])


def test_console_script_prints_only_json(real_demo_path) -> None:
    exe = Path(sys.executable).with_name("demodiffusion")
    proc = subprocess.run([str(exe), "retarget", str(real_demo_path), "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["frames"] == 282


def test_bench_retarget_reports_side_by_side(capsys) -> None:
    r = run_json(capsys, "bench", "retarget", "--repeats", "1", "--json")
    assert r["frames"] == 282
    for key in ("zero-phase", "ema", "none"):
        assert r[key]["whole_s"] > 0 and r[key]["per_frame_ms"] > 0
    assert r["ratio_to_target"] == pytest.approx(r["zero-phase"]["whole_s"] / 0.2)


def test_retarget_refuses_millimetres_and_warns_out_of_reach(capsys, real_demo_path, tmp_path) -> None:
    real = np.load(real_demo_path)
    mm = tmp_path / "mm.npy"
    np.save(mm, np.round(real * 1000).astype(np.int64))
    assert main(["retarget", str(mm), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "millimetres" in captured.err
    far = tmp_path / "far.npy"
    np.save(far, real + np.array([0.9, 0.0, 0.0]))
    r = run_json(capsys, "retarget", str(far), "--json")
    assert len(r["warnings"]) == 1 and "out of the robot's reach" in r["warnings"][0]
    assert len(r["unreachable_frames"]) == 282


def test_retarget_human_output_names_outliers_and_flip(capsys, real_demo_path) -> None:
    assert main(["retarget", str(real_demo_path)]) == 0
    out = capsys.readouterr().out
    assert "outlier frames" in out and "gripper_flipped" in out
