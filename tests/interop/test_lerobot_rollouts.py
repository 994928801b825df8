"""`export lerobot` of stored rollouts (app/commands/lerobot_rollouts.py): the studio's
rollouts, made by the real service, against their own MCAP logs (joints, actions, TCP,
the laptop's logged hinge angle, the logged camera JPEGs), through our importer, and
refused by name where they cannot map. LeRobot's own reader of the same export is
test_lerobot_compat.py."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

from app.cli import main
from demodiffusion_core.interop.lerobot import read_episodes
from demodiffusion_core.logs.rollout_log import RolloutLog, read_rollout_log
from tests.interop.conftest import ROLLOUT_TASKS, StoredRollouts

pytestmark = pytest.mark.slow  # the service makes demos and rollouts (~25 s), replays and encodes videos


def _log(stored: StoredRollouts, task: str) -> RolloutLog:
    return read_rollout_log(stored.data / "rollouts" / stored.rollouts[task] / "rollout.mcap")


def test_rollouts_export_matches_their_logs_and_imports(stored_rollouts: StoredRollouts, tmp_path: Path, capsys) -> None:
    from demodiffusion_core.sim.tasks import make_task

    assert main(["export", "lerobot", "--data", str(stored_rollouts.data), "--out", str(tmp_path / "lr"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    logs = {t: _log(stored_rollouts, t) for t in ROLLOUT_TASKS}
    assert (out["fps"], out["robot_type"], out["episodes"], out["tasks"], out["skipped"]) == (15, "panda", 2, 2, [])
    assert out["frames"] == sum(log.steps for log in logs.values())
    eps = {ep.task: ep for ep in read_episodes(tmp_path / "lr")}
    assert set(eps) == set(ROLLOUT_TASKS)
    for task, log in logs.items():
        ep, n = eps[task], log.steps
        assert ep.prompt == make_task(task).prompt and ep.num_frames == n == len(log.q) - 1
        np.testing.assert_array_equal(ep.q, log.q[:n].astype(np.float32))  # the observation before each action
        np.testing.assert_array_equal(ep.gripper_opening, log.gripper_opening[:n].astype(np.float32))
        np.testing.assert_array_equal(ep.actions, log.actions.astype(np.float32))
        np.testing.assert_array_equal(ep.executed_actions, ep.actions)
        np.testing.assert_allclose(ep.tcp_pose[:, :3, 3], log.tcp_positions[:n], atol=1e-6)
        np.testing.assert_allclose(ep.timestamps, log.times[:n], atol=1e-6)
        assert (ep.extra["rollout_id"], ep.extra["demo_id"], ep.extra["method"], ep.extra["success"]) == (
            stored_rollouts.rollouts[task], stored_rollouts.demos[task], "kinematic", str(log.result.success).lower())
    # the object state came from a replay; the log's own articulation agrees step by step
    hinge = logs["close_laptop"].object_joints["laptop_hinge"]
    np.testing.assert_allclose(eps["close_laptop"].object_state[:, 10], hinge[:len(eps["close_laptop"].q)], atol=1e-6)
    assert np.ptp(hinge) > 0.5  # the lid moved: the check is not on a constant

    # our importer turns the export into a training dataset folder with the same arrays
    assert main(["import", "lerobot", str(tmp_path / "lr"), "--out", str(tmp_path / "ds"), "--json"]) == 0
    manifest = json.loads((tmp_path / "ds/manifest.json").read_text())
    for entry in manifest["episodes"]:
        with np.load(tmp_path / "ds" / entry["file"]) as z:
            ep = eps[str(z["task"])]
            for key, value in (("q", ep.q), ("actions", ep.actions), ("object_state", ep.object_state),
                               ("tcp_pose", ep.tcp_pose)):
                np.testing.assert_allclose(z[key], value, atol=1e-6, err_msg=key)
            assert str(z["prompt"]) == ep.prompt


def test_rollout_videos_show_what_the_log_showed(stored_rollouts: StoredRollouts, rollout_videos_export: Path) -> None:
    import base64
    import io

    from PIL import Image

    from demodiffusion_core.logs.mcap_io import read_mcap

    eps = {ep.task: ep for ep in read_episodes(rollout_videos_export)}
    for task in ROLLOUT_TASKS:
        path = stored_rollouts.data / "rollouts" / stored_rollouts.rollouts[task] / "rollout.mcap"
        contents = read_mcap(path)
        for cam in ("exterior", "wrist"):
            logged = contents.on(f"/camera/{cam}/image")
            frames = eps[task].images[cam]
            assert logged and frames.shape == (eps[task].num_frames, 240, 320, 3)
            every = 4  # the service's image_every: image k is the observation of step 4 k
            for k, message in enumerate(logged):
                if every * k >= len(frames):
                    break  # the log's last image is of the final state, after the last action
                jpeg = np.asarray(Image.open(io.BytesIO(base64.b64decode(message.data["data"]))).convert("RGB"), dtype=float)
                err = np.abs(frames[every * k].astype(float) - jpeg).mean()
                assert err < 8, (task, cam, k, err)  # AV1 against JPEG of one rendering


def _real_robot_log(folder: Path) -> None:
    """A rollout log as the service writes one for a real arm (no images, no world source,
    extra.robot = its name); a simulated arm stands in for its observations."""
    from demodiffusion_core.logs.rollout_log import RolloutLogger, RolloutMetadata
    from demodiffusion_core.rollout import ReplanRecord
    from demodiffusion_core.sim.episodes import episode_layout
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task

    task = make_task("close_laptop")
    env = TaskEnv(task, episode_layout(task, 0, stream="eval"))
    meta = RolloutMetadata("kinematic", 0.0, 0, task.name, "demo-000000000000", extra=(("robot", "franka"),))
    folder.mkdir(parents=True)
    try:
        with RolloutLogger(folder / "rollout.mcap", metadata=meta, env=env) as logger:
            obs = env.reset()
            logger.on_step(obs)
            chunk = np.zeros((10, 8))
            logger.on_replan(ReplanRecord(0, obs, chunk, chunk, chunk[:2], 0.0))
            for action in chunk[:2]:
                logger.on_step(env.step(action))
    finally:
        env.close()


def test_rollouts_that_cannot_map_are_refused_by_name(stored_rollouts: StoredRollouts, tmp_path: Path, capsys) -> None:
    data = tmp_path / "data"
    shutil.copytree(stored_rollouts.data, data)
    shutil.rmtree(data / "demos" / stored_rollouts.demos["pick_bear"])  # rollouts keep their logs
    gone = stored_rollouts.rollouts["pick_bear"]
    _real_robot_log(data / "rollouts" / "roll-000000000000")
    assert main(["export", "lerobot", "--data", str(data), "--out", str(tmp_path / "lr")]) == 2
    err = capsys.readouterr().err
    assert f"rollout {gone}: its demo" in err and "is not in" in err and "2 of 3 rollouts" in err
    assert "rollout roll-000000000000: ran on robot 'franka', not the simulator" in err
    assert not (tmp_path / "lr").exists() and not (tmp_path / "lr.partial").exists()

    assert main(["export", "lerobot", "--data", str(data / "rollouts"), "--out", str(tmp_path / "lr"), "--json",
                 "--skip-unmappable"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 1 and sorted(s["rollout"] for s in out["skipped"]) == sorted([gone, "roll-000000000000"])
    (ep,) = read_episodes(tmp_path / "lr", videos=False)
    assert ep.task == "close_laptop"

    # a log whose scene no longer matches its demo (here: its recorded layout moved) is refused
    sidecar = data / "demos" / stored_rollouts.demos["close_laptop"] / "demo.json"
    demo = json.loads(sidecar.read_text())
    demo["layout"]["objects"][0]["pos"][0] += 0.05
    sidecar.write_text(json.dumps(demo))
    one = data / "rollouts" / stored_rollouts.rollouts["close_laptop"]
    assert main(["export", "lerobot", "--data", str(one), "--out", str(tmp_path / "lr3")]) == 2
    assert "off its logged pose at step 0" in capsys.readouterr().err

    assert main(["export", "lerobot", "--data", str(tmp_path / "lr"), "--out", str(tmp_path / "lr4")]) == 2
    assert "neither a dataset folder" in capsys.readouterr().err


def test_a_log_that_records_its_layout_is_replayed_in_it(tmp_path: Path) -> None:
    from app.commands.lerobot_rollouts import Unmappable, _scene
    from demodiffusion_core.logs.rollout_log import RolloutMetadata

    layout = {"objects": [{"name": "laptop", "pos": [0.5, 0.0, 0.0], "yaw": 0.1}], "params": {}}
    meta = RolloutMetadata("kinematic", 0.0, 0, "close_laptop", "demo-000000000000",
                           extra=(("layout", json.dumps(layout)),))
    assert _scene(meta, tmp_path / "demos", "rollout x") == (layout, "")  # no demo needed
    with pytest.raises(Unmappable, match="its demo demo-000000000000 is not in"):
        _scene(RolloutMetadata("kinematic", 0.0, 0, "close_laptop", "demo-000000000000"), tmp_path / "demos", "x")
