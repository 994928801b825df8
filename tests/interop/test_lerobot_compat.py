"""LeRobot's own code against our LeRobotDataset v3.0 files, in a venv of its own.

LeRobot cannot be a dependency (DESIGN.md section 7: lerobot needs another torch;
lerobot-dataset pins OpenCV < 4.13). Its environment, `.venv-lerobot` (git-ignored), is
made on first use from `LEROBOT_REQUIREMENTS` when DEMODIFFUSION_LEROBOT=1 (what
`make verify-lerobot` sets); without it and without the venv these tests skip. The
venv holds CUDA builds of torch and torchvision from PyPI (lerobot-dataset imports
torchvision, whose PyPI wheels need libtorch_cuda; its pyav video backend needs
torchvision's VideoReader, removed after 0.25), about 6 GB: too heavy for the default CI
run (see README "Interop").

1. LeRobotDataset reads our export (with videos, video_backend="pyav") and sees the
   same frames, actions, tasks and images.
2. LeRobotDataset.create/add_frame/save_episode/finalize writes episodes; our importer
   reads them back as the same arrays.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demodiffusion_core.interop.lerobot import FEATURES, read_episodes, write_dataset

REPO_ROOT = Path(__file__).resolve().parents[2]
LEROBOT_ENV = Path(os.environ.get("DEMODIFFUSION_LEROBOT_VENV", REPO_ROOT / ".venv-lerobot"))
RUNNER = Path(__file__).with_name("lerobot_runner.py")
LEROBOT_REQUIREMENTS = ("lerobot-dataset==0.4.4", "torch==2.10.0", "torchvision==0.25.0")


def lerobot_python() -> Path:
    """The Python of `.venv-lerobot`, created (venv + pip install) when allowed and missing."""
    python = LEROBOT_ENV / "bin" / "python"
    if python.is_file():
        return python
    if os.environ.get("DEMODIFFUSION_LEROBOT") != "1":
        pytest.skip(f"LeRobot's venv {LEROBOT_ENV} is absent; `make verify-lerobot` makes it and runs these tests")
    env = dict(os.environ, PIP_FIND_LINKS="")  # the project's CPU torch wheel does not fit PyPI's torchvision
    for cmd in ([sys.executable, "-m", "venv", str(LEROBOT_ENV)],
                [str(python), "-m", "pip", "install", "-q", *LEROBOT_REQUIREMENTS]):
        subprocess.run(cmd, check=True, env=env)
    return python


def _run(*args: str) -> None:
    python = lerobot_python()
    proc = subprocess.run([str(python), str(RUNNER), *args], capture_output=True, text=True, timeout=900,
                          env=dict(os.environ, HF_HUB_OFFLINE="1", HF_DATASETS_OFFLINE="1"))
    assert proc.returncode == 0, proc.stderr[-3000:]


def _episodes():
    from tests.interop.test_lerobot import _episode

    rng = np.random.default_rng(5)
    return [_episode(rng, n, p, ("exterior", "wrist")) for n, p in
            ((14, "close the laptop"), (9, "wipe the table"), (11, "close the laptop"))]


def test_lerobot_reads_our_export(tmp_path: Path) -> None:
    eps = _episodes()
    write_dataset(eps, tmp_path / "lr", videos=True)
    _run("read", str(tmp_path / "lr"), str(tmp_path / "seen.npz"))
    seen = np.load(tmp_path / "seen.npz")
    meta = json.loads(str(seen["meta"]))
    assert (meta["fps"], meta["robot_type"], meta["total_episodes"], meta["num_frames"]) == (15, "panda", 3, 34)
    assert sorted(meta["video_keys"]) == ["observation.images.exterior", "observation.images.wrist"]
    assert list(seen["tasks"]) == [e.prompt for e in eps for _ in range(e.num_frames)]
    np.testing.assert_array_equal(seen["value/episode_index"].reshape(-1), np.repeat([0, 1, 2], [14, 9, 11]))
    np.testing.assert_array_equal(seen["value/frame_index"].reshape(-1), np.concatenate([np.arange(e.num_frames) for e in eps]))
    actions = np.concatenate([e.actions for e in eps]).astype(np.float32)
    np.testing.assert_array_equal(seen["value/action"], actions)
    state = np.concatenate([np.concatenate([e.q, e.gripper_opening[:, None]], 1) for e in eps]).astype(np.float32)
    np.testing.assert_array_equal(seen["value/observation.state"], state)
    for cam in ("exterior", "wrist"):
        frames = np.concatenate([e.images[cam] for e in eps]).astype(float)
        got = seen[f"image/observation.images.{cam}"].astype(float)
        assert got.shape == frames.shape
        assert np.abs(got - frames).mean() < 6  # lossy AV1, the same frames in the same order


def test_our_importer_reads_what_lerobot_wrote(tmp_path: Path) -> None:
    eps = _episodes()
    spec = {"fps": np.int64(15), "robot_type": np.str_("panda"), "lengths": np.array([e.num_frames for e in eps]),
            "prompts": np.array([e.prompt for e in eps]),
            "features": np.str_(json.dumps({k: {"dtype": d, "shape": [len(n)], "names": n} for k, (d, n) in FEATURES.items()}))}
    from demodiffusion_core.interop.lerobot import frame_values

    for i, e in enumerate(eps):
        for k, v in frame_values(e).items():
            spec[f"{k}/{i}"] = v
    np.savez(tmp_path / "spec.npz", **spec)
    _run("write", str(tmp_path / "made"), str(tmp_path / "spec.npz"))
    back = list(read_episodes(tmp_path / "made"))
    assert [b.prompt for b in back] == [e.prompt for e in eps]
    for a, b in zip(eps, back):
        np.testing.assert_array_equal(b.q, a.q.astype(np.float32))
        np.testing.assert_array_equal(b.actions, a.actions.astype(np.float32))
        np.testing.assert_array_equal(b.object_state, a.object_state.astype(np.float32))
        np.testing.assert_allclose(b.tcp_pose, a.tcp_pose, atol=1e-6)
        np.testing.assert_allclose(b.timestamps, np.arange(a.num_frames) / 15, atol=1e-6)
