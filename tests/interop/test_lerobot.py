"""LeRobotDataset v3.0 export and import (demodiffusion_core/interop/lerobot.py), checked
with pyarrow/PyAV directly and by round trips; LeRobot's own reader is
test_lerobot_compat.py (its own venv)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

from app.cli import main
from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.interop.lerobot import (
    RobotEpisode,
    matrix_from_ee_pose,
    quat_wxyz_from_matrix,
    read_episodes,
    write_dataset,
)
from tests.policy.conftest import write_dataset as write_toy_dataset


def _episode(rng: np.random.Generator, n: int, prompt: str, cameras: tuple[str, ...] = ()) -> RobotEpisode:
    from scipy.spatial.transform import Rotation

    tcp = np.tile(np.eye(4), (n, 1, 1))
    tcp[:, :3, :3] = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
    tcp[:, :3, 3] = rng.normal(scale=0.3, size=(n, 3))
    yy, xx = np.mgrid[0:48, 0:64]
    images = {cam: np.stack([np.stack([(xx * 3 + 5 * t + 40 * c) % 256, (yy * 4) % 256, np.full_like(xx, 128)], -1)
                             .astype(np.uint8) for t in range(n)]) for c, cam in enumerate(cameras)}
    return RobotEpisode(q=rng.normal(size=(n, 7)), dq=rng.normal(size=(n, 7)), gripper_opening=rng.uniform(size=n),
                        tcp_pose=tcp, object_state=rng.normal(size=(n, 11)), actions=rng.normal(size=(n, 8)),
                        executed_actions=rng.normal(size=(n, 8)), timestamps=np.arange(n) / 15, prompt=prompt,
                        task=prompt.replace(" ", "_"), images=images, extra={"seed": str(n)})


def test_quaternion_round_trip() -> None:
    from scipy.spatial.transform import Rotation

    R = Rotation.random(20, random_state=0).as_matrix()
    T = np.tile(np.eye(4), (20, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = np.arange(60).reshape(20, 3)
    pose = np.concatenate([T[:, :3, 3], quat_wxyz_from_matrix(R)], axis=1)
    assert np.all(pose[:, 3] >= 0)
    np.testing.assert_allclose(matrix_from_ee_pose(pose), T, atol=1e-12)


def test_files_are_v3_layout_and_read_back(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(0)
    eps = [_episode(rng, 12, "close the laptop"), _episode(rng, 7, "wipe the table"), _episode(rng, 5, "close the laptop")]
    info = write_dataset(eps, tmp_path / "lr")
    root = tmp_path / "lr"
    assert info == json.loads((root / "meta/info.json").read_text())
    assert (info["codebase_version"], info["fps"], info["robot_type"]) == ("v3.0", 15, "panda")
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 24, 2)
    assert not (tmp_path / "lr.partial").exists()

    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    state_type = data.schema.field("observation.state").type  # HF datasets' Sequence(float32, length=8)
    assert pa.types.is_fixed_size_list(state_type) and state_type.list_size == 8 and state_type.value_type == pa.float32()
    np.testing.assert_array_equal(data["index"].to_numpy(), np.arange(24))
    np.testing.assert_array_equal(data["episode_index"].to_numpy(), [0] * 12 + [1] * 7 + [2] * 5)
    np.testing.assert_array_equal(data["task_index"].to_numpy(), [0] * 12 + [1] * 7 + [0] * 5)
    np.testing.assert_allclose(data["timestamp"].to_numpy()[12:19], np.arange(7) / 15, rtol=1e-6)
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pandas()
    assert list(tasks.index) == ["close the laptop", "wipe the table"] and list(tasks["task_index"]) == [0, 1]
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pandas()
    assert list(episodes["length"]) == [12, 7, 5] and list(episodes["dataset_from_index"]) == [0, 12, 19]
    assert [list(t) for t in episodes["tasks"]] == [["close the laptop"], ["wipe the table"], ["close the laptop"]]
    stats = json.loads((root / "meta/stats.json").read_text())
    all_actions = np.concatenate([e.actions for e in eps]).astype(np.float32)
    np.testing.assert_allclose(stats["action"]["mean"], all_actions.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["action"]["std"], all_actions.std(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(stats["action"]["min"], all_actions.min(0), rtol=1e-6)

    back = list(read_episodes(root))
    assert [b.prompt for b in back] == [e.prompt for e in eps] and [b.task for b in back] == [e.task for e in eps]
    for a, b in zip(eps, back):
        for name in ("q", "dq", "gripper_opening", "object_state", "actions", "executed_actions"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name).astype(np.float32), rtol=0, atol=0)
        np.testing.assert_allclose(b.tcp_pose, a.tcp_pose, atol=1e-6)
        assert b.extra["seed"] == a.extra["seed"]


def test_videos_round_trip_through_pyav(tmp_path: Path) -> None:
    import av

    rng = np.random.default_rng(1)
    eps = [_episode(rng, 9, "close the laptop", ("exterior", "wrist")), _episode(rng, 6, "wipe the table", ("exterior", "wrist"))]
    info = write_dataset(eps, tmp_path / "lr", videos=True)
    feat = info["features"]["observation.images.exterior"]
    assert feat["dtype"] == "video" and feat["shape"] == [48, 64, 3] and feat["info"]["video.codec"] == "av1"
    path = tmp_path / "lr/videos/observation.images.exterior/chunk-000/file-000.mp4"
    with av.open(str(path)) as c:
        assert c.streams.video[0].frames in (0, 15) and sum(1 for _ in c.decode(video=0)) == 15
    import pandas as pd

    episodes = pd.read_parquet(tmp_path / "lr/meta/episodes")
    np.testing.assert_allclose(episodes["videos/observation.images.wrist/from_timestamp"], [0.0, 9 / 15])
    np.testing.assert_allclose(episodes["videos/observation.images.wrist/to_timestamp"], [9 / 15, 15 / 15])
    back = list(read_episodes(tmp_path / "lr"))
    for a, b in zip(eps, back):
        for cam in ("exterior", "wrist"):
            err = np.abs(b.images[cam].astype(float) - a.images[cam].astype(float))
            assert b.images[cam].shape == a.images[cam].shape and err.mean() < 6, err.mean()


def test_export_refuses_mismatched_input_and_leaves_nothing(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    with pytest.raises(ValidationError, match="cameras"):
        write_dataset([_episode(rng, 4, "a", ("exterior",)), _episode(rng, 4, "b", ("wrist",))], tmp_path / "x", videos=True)
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.partial").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    with pytest.raises(ValidationError, match="not empty"):
        write_dataset([_episode(rng, 4, "a")], tmp_path / "full")
    assert (tmp_path / "full" / "keep.txt").read_text() == "mine"


def test_import_refuses_missing_features_by_name(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    write_dataset([_episode(rng, 4, "a")], tmp_path / "lr")
    info_path = tmp_path / "lr/meta/info.json"
    info = json.loads(info_path.read_text())
    for key in ("observation.environment_state", "observation.ee_pose"):
        del info["features"][key]
    info["features"]["action"]["shape"] = [7]
    info_path.write_text(json.dumps(info))
    with pytest.raises(DemoFormatError) as err:
        list(read_episodes(tmp_path / "lr"))
    text = str(err.value)
    assert "observation.environment_state (11 values" in text and "action with shape [8] (has [7])" in text
    assert "observation.ee_pose" in text
    info["codebase_version"] = "v2.1"
    info_path.write_text(json.dumps(info))
    with pytest.raises(DemoFormatError, match="v2.1"):
        list(read_episodes(tmp_path / "lr"))


def test_cli_export_then_import_is_a_training_dataset(tmp_path: Path, capsys) -> None:
    from demodiffusion_core.policy.data import load_windows
    from demodiffusion_core.robot.model import PandaModel

    toy = write_toy_dataset(tmp_path / "toy", episodes=3, steps=12)
    assert main(["export", "lerobot", "--data", str(toy), "--out", str(tmp_path / "lr"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["episodes"], out["frames"], out["tasks"], out["fps"]) == (3, 36, 2, 15)
    # drop the TCP pose: the importer recomputes it with pinocchio FK from the joints
    info_path = tmp_path / "lr/meta/info.json"
    info = json.loads(info_path.read_text())
    del info["features"]["observation.ee_pose"]
    info_path.write_text(json.dumps(info))
    assert main(["import", "lerobot", str(tmp_path / "lr"), "--out", str(tmp_path / "back"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["episodes"], out["frames"]) == (3, 36)
    assert out["prompts"] == ["reach the left target", "reach the right target"]
    files = sorted((toy / "episodes").glob("*.npz"))
    back = sorted((tmp_path / "back/episodes").glob("*.npz"))
    for f, g in zip(files, back):
        a, b = np.load(f), np.load(g)
        np.testing.assert_allclose(b["q"], a["q"].astype(np.float32), atol=0)
        np.testing.assert_allclose(b["actions"], a["actions"].astype(np.float32), atol=0)
        np.testing.assert_allclose(b["tcp_pose"], PandaModel().fk(b["q"]), atol=1e-12)
        assert str(b["prompt"]) == str(a["prompt"])
    windows = load_windows(tmp_path / "back", horizon=10, n_obs_steps=2)
    assert windows is not None
    assert main(["import", "lerobot", str(tmp_path / "lr"), "--out", str(tmp_path / "back")]) == 2  # not empty: refused
    assert "not empty" in capsys.readouterr().err


def _recorded_dataset(root: Path, steps: int = 8) -> tuple[Path, dict[str, np.ndarray]]:
    """A one-episode dataset folder of a short simulated episode, and the frames the
    policy cameras showed while it was recorded (before each step's action)."""
    from demodiffusion_core.sim.episodes import episode_layout
    from demodiffusion_core.sim.scene import POLICY_CAMERAS
    from demodiffusion_core.sim.task import TaskEnv, layout_to_dict
    from demodiffusion_core.sim.tasks import make_task

    task = make_task("close_laptop")
    layout = episode_layout(task, 3, stream="train")
    env = TaskEnv(task, layout)
    rng = np.random.default_rng(0)
    rec: dict[str, list] = {k: [] for k in ("q", "dq", "gripper_opening", "tcp_pose", "object_state", "actions")}
    frames: dict[str, list] = {c: [] for c in POLICY_CAMERAS}
    try:
        obs = env.reset()
        for _ in range(steps):
            action = np.concatenate([rng.normal(scale=0.3, size=7), [0.0]])
            for key, value in (("q", obs.robot.q), ("dq", obs.robot.dq), ("gripper_opening", obs.robot.gripper_opening),
                               ("tcp_pose", obs.robot.tcp_pose), ("object_state", obs.object_state), ("actions", action)):
                rec[key].append(np.array(value, dtype=np.float64))
            for c in POLICY_CAMERAS:
                frames[c].append(env.robot.render(c, 320, 240))
            obs = env.step(action)
    finally:
        env.close()
    arrays = {k: np.stack(v) for k, v in rec.items()}
    arrays.update(executed_actions=arrays["actions"], timestamps=np.arange(steps) / 15, rate_hz=np.float64(15),
                  task=np.str_(task.name), prompt=np.str_(task.prompt), seed=np.int64(3),
                  layout=np.str_(json.dumps(layout_to_dict(layout))), distractors=np.int64(0),
                  action_noise_std=np.float64(0), format_version=np.int64(1))
    (root / "episodes").mkdir(parents=True)
    np.savez_compressed(root / "episodes/close_laptop-000003.npz", **arrays)
    (root / "manifest.json").write_text(json.dumps({
        "format": "demodiffusion-sim-dataset", "format_version": 1, "family": "paper", "generation": {},
        "episodes": [{"file": "episodes/close_laptop-000003.npz", "task": task.name, "seed": 3, "steps": steps}]}))
    return root, {c: np.stack(f) for c, f in frames.items()}


def test_videos_of_a_sim_dataset_are_rendered_by_replay(tmp_path: Path, capsys) -> None:
    data, seen = _recorded_dataset(tmp_path / "ds")
    assert main(["export", "lerobot", "--data", str(data), "--out", str(tmp_path / "lr"), "--videos", "--json"]) == 0
    assert "observation.images.wrist" in json.loads(capsys.readouterr().out)["features"]
    (ep,) = read_episodes(tmp_path / "lr")
    for cam, frames in seen.items():
        err = np.abs(ep.images[cam].astype(float) - frames.astype(float))
        assert ep.images[cam].shape == frames.shape and err.mean() < 6, (cam, err.mean())

    # an episode the simulation no longer reproduces is refused, and nothing is written
    path = data / "episodes/close_laptop-000003.npz"
    arrays = dict(np.load(path))
    arrays["q"] = arrays["q"] + np.where(np.arange(len(arrays["q"]))[:, None] >= 4, 1e-3, 0.0)
    np.savez_compressed(path, **arrays)
    assert main(["export", "lerobot", "--data", str(data), "--out", str(tmp_path / "lr2"), "--videos"]) == 2
    assert "left the recording at step 4" in capsys.readouterr().err
    assert not (tmp_path / "lr2").exists() and not (tmp_path / "lr2.partial").exists()
