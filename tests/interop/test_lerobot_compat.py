"""LeRobot's own code against our LeRobotDataset v3.0 files, in a venv of its own.

LeRobot cannot be a dependency (DESIGN.md section 7: lerobot needs another torch;
lerobot-dataset pins OpenCV < 4.13), so its reader and writer run in the environment of
`lerobot_env.py`: lerobot-dataset 0.4.4 with PyPI's torch 2.10 / torchvision 0.25 from
`lerobot-lock.txt`, kept under ~/.cache/demodiffusion/ per lock and reused across checkouts.
CI (.ci/run) sets DEMODIFFUSION_LEROBOT=1: the environment is made on first use (minutes)
and a failure to make it fails these tests. Without the variable they run when the
environment already exists and skip otherwise (no surprise 4 GB download);
DEMODIFFUSION_LEROBOT=0 skips them.

1. LeRobotDataset reads our export (with videos, video_backend="pyav") and sees the
   same frames, actions, tasks and images.
2. LeRobotDataset.create/add_frame/save_episode/finalize writes episodes; our importer
   reads them back as the same arrays.
3. LeRobotDataset reads the export of stored rollouts (the studio's rollouts, with videos)
   and sees their logged actions and states, our object states and the same video frames.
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
from demodiffusion_core.logs.rollout_log import read_rollout_log
from tests.interop.conftest import StoredRollouts

RUNNER = Path(__file__).with_name("lerobot_runner.py")


@pytest.fixture(scope="module")
def lerobot_python(request: pytest.FixtureRequest) -> Path:
    """The Python of LeRobot's environment (made here on first use when CI asks for it)."""
    from tests.interop import lerobot_env

    mode = os.environ.get("DEMODIFFUSION_LEROBOT", "")
    venv = lerobot_env.venv_dir()
    if mode == "0" or (mode != "1" and not lerobot_env.is_complete(venv)):
        pytest.skip(f"LeRobot's environment {venv} is not made; DEMODIFFUSION_LEROBOT=1 (CI, `make verify-lerobot`) "
                    "makes it and runs these tests")
    capture = request.config.pluginmanager.getplugin("capturemanager")
    with capture.global_and_fixture_disabled():  # pip's minutes of output go to the terminal, not into a capture
        return lerobot_env.ensure(log=lambda m: print(f"\n{m}", file=sys.stderr, flush=True))


def _run(python: Path, *args: str) -> None:
    proc = subprocess.run([str(python), str(RUNNER), *args], check=False, capture_output=True, text=True, timeout=900,
                          env=dict(os.environ, HF_HUB_OFFLINE="1", HF_DATASETS_OFFLINE="1"))
    assert proc.returncode == 0, proc.stderr[-3000:]


def _episodes():
    from tests.interop.test_lerobot import _episode

    rng = np.random.default_rng(5)
    return [_episode(rng, n, p, ("exterior", "wrist")) for n, p in
            ((14, "close the laptop"), (9, "wipe the table"), (11, "close the laptop"))]


def test_lerobot_reads_our_export(tmp_path: Path, lerobot_python: Path) -> None:
    eps = _episodes()
    write_dataset(eps, tmp_path / "lr", videos=True)
    _run(lerobot_python, "read", str(tmp_path / "lr"), str(tmp_path / "seen.npz"))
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


def test_our_importer_reads_what_lerobot_wrote(tmp_path: Path, lerobot_python: Path) -> None:
    eps = _episodes()
    spec = {"fps": np.int64(15), "robot_type": np.str_("panda"), "lengths": np.array([e.num_frames for e in eps]),
            "prompts": np.array([e.prompt for e in eps]),
            "features": np.str_(json.dumps({k: {"dtype": d, "shape": [len(n)], "names": n} for k, (d, n) in FEATURES.items()}))}
    from demodiffusion_core.interop.lerobot import frame_values

    for i, e in enumerate(eps):
        for k, v in frame_values(e).items():
            spec[f"{k}/{i}"] = v
    np.savez(tmp_path / "spec.npz", **spec)
    _run(lerobot_python, "write", str(tmp_path / "made"), str(tmp_path / "spec.npz"))
    back = list(read_episodes(tmp_path / "made"))
    assert [b.prompt for b in back] == [e.prompt for e in eps]
    for a, b in zip(eps, back):
        np.testing.assert_array_equal(b.q, a.q.astype(np.float32))
        np.testing.assert_array_equal(b.actions, a.actions.astype(np.float32))
        np.testing.assert_array_equal(b.object_state, a.object_state.astype(np.float32))
        np.testing.assert_allclose(b.tcp_pose, a.tcp_pose, atol=1e-6)
        np.testing.assert_allclose(b.timestamps, np.arange(a.num_frames) / 15, atol=1e-6)


@pytest.mark.slow
def test_lerobot_reads_our_rollout_export(stored_rollouts: StoredRollouts, rollout_videos_export: Path, tmp_path: Path,
                                          lerobot_python: Path) -> None:
    ours = list(read_episodes(rollout_videos_export))
    logs = [read_rollout_log(stored_rollouts.data / "rollouts" / e.extra["rollout_id"] / "rollout.mcap") for e in ours]
    _run(lerobot_python, "read", str(rollout_videos_export), str(tmp_path / "seen.npz"))
    seen = np.load(tmp_path / "seen.npz")
    meta = json.loads(str(seen["meta"]))
    n = [log.steps for log in logs]
    assert (meta["fps"], meta["robot_type"], meta["total_episodes"], meta["num_frames"]) == (15, "panda", 2, sum(n))
    assert sorted(meta["video_keys"]) == ["observation.images.exterior", "observation.images.wrist"]
    assert list(seen["tasks"]) == [e.prompt for e in ours for _ in range(e.num_frames)]
    # what LeRobot sees against the rollouts' own logs
    np.testing.assert_array_equal(seen["value/action"], np.concatenate([log.actions for log in logs]).astype(np.float32))
    state = np.concatenate([np.column_stack([log.q[:k], log.gripper_opening[:k]]) for log, k in zip(logs, n)])
    np.testing.assert_array_equal(seen["value/observation.state"], state.astype(np.float32))
    np.testing.assert_array_equal(seen["value/observation.environment_state"],
                                  np.concatenate([e.object_state for e in ours]).astype(np.float32))
    for cam in ("exterior", "wrist"):  # LeRobot's decoding of the videos against ours (PyAV) of the same files
        got = seen[f"image/observation.images.{cam}"].astype(float)
        frames = np.concatenate([e.images[cam] for e in ours]).astype(float)
        assert got.shape == frames.shape and np.abs(got - frames).mean() < 1
