"""`demodiffusion sim ...` in process, on the test-only PickBox task.

The task registry may still be empty, so each test registers `tests.sim.toy_task.PickBox`
with monkeypatch. Subprocess calls of the console script would not see it; these tests
call `app.cli.main` in this process instead (worker processes do see it: jobs carry
the task object, whose class they import by module path).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main  # first: it selects headless EGL before mujoco is imported
from demodiffusion_core.sim.episodes import episode_layout, run_expert_episode
from demodiffusion_core.sim.tasks import TASK_CLASSES
from tests.sim.toy_task import PickBox

EXPERT_KEYS = {"task", "episodes", "success_rate", "seconds"}


@pytest.fixture
def toy(monkeypatch) -> PickBox:
    monkeypatch.setitem(TASK_CLASSES, PickBox.name, PickBox)
    return PickBox()


def run_json(capsys, *args: str) -> dict:
    assert main(list(args)) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1, "--json prints one line: one JSON object"
    return json.loads(out)


def run_fails(capsys, *args: str) -> str:
    """Run a command that must exit 2; return its one-line error message."""
    assert main(list(args)) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    return captured.err.strip().splitlines()[-1]


def test_tasks_json_lists_name_prompt_and_rule(capsys, toy) -> None:
    r = run_json(capsys, "sim", "tasks", "--json")
    mine = [t for t in r["tasks"] if t["name"] == "pick_box"]
    assert mine == [{"name": "pick_box", "prompt": "pick up the box", "success_rule": "box above 10 cm"}]
    assert all({"name", "prompt", "success_rule"} <= set(t) for t in r["tasks"])


def test_experts_json_keys_and_success(capsys, toy) -> None:
    r = run_json(capsys, "sim", "experts", "--task", "pick_box", "--episodes", "2", "--seed", "1",
                 "--workers", "1", "--json")
    assert EXPERT_KEYS <= set(r)
    assert r["task"] == "pick_box" and r["episodes"] == 2 and r["seconds"] > 0
    assert r["success_rate"] == 1.0 and r["failed_seeds"] == [] and r["errors"] == {}


def test_expert_episode_is_deterministic_for_a_seed(toy) -> None:
    a = run_expert_episode(toy, 5, action_noise_std=0.3)
    b = run_expert_episode(toy, 5, action_noise_std=0.3)
    c = run_expert_episode(toy, 6, action_noise_std=0.3)
    for key in ("q", "dq", "gripper_opening", "tcp_pose", "object_state", "actions", "executed_actions"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert a.layout == b.layout and a.layout != c.layout
    assert not np.array_equal(a.object_state[0], c.object_state[0])
    # the noise is executed, the label is the clean action
    assert not np.allclose(a.actions, a.executed_actions)
    np.testing.assert_array_equal(a.actions[:, 7], a.executed_actions[:, 7])
    # noise does not move the scene: same layout with and without it
    assert run_expert_episode(toy, 5, action_noise_std=0.0).layout == a.layout == episode_layout(toy, 5)


@pytest.mark.parametrize("command", [
    ["sim", "experts", "--task", "no_such_task", "--episodes", "1"],
    ["sim", "render", "--task", "no_such_task", "--out", "x.png"],
    ["sim", "human-demo", "--task", "no_such_task", "--out", "x.npy"],
    ["sim", "dataset", "--tasks", "no_such_task", "--episodes", "1", "--out", "d"],
])
def test_unknown_task_exits_2_naming_the_known_ones(capsys, toy, tmp_path, monkeypatch, command) -> None:
    monkeypatch.chdir(tmp_path)
    message = run_fails(capsys, *command)
    assert "no_such_task" in message and "pick_box" in message
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.parametrize("flags, named", [
    (["--episodes", "0"], "--episodes"),
    (["--episodes", "-3"], "--episodes"),
    (["--episodes", "1", "--seed", "-1"], "--seed"),
    (["--episodes", "1", "--workers", "0"], "--workers"),
    (["--episodes", "1", "--distractors", "-1"], "--distractors"),
    (["--episodes", "1", "--spread", "0"], "--spread"),
    (["--episodes", "1", "--action-noise", "-0.1"], "--action-noise"),
])
def test_experts_bad_arguments_exit_2(capsys, toy, flags, named) -> None:
    message = run_fails(capsys, "sim", "experts", "--task", "pick_box", *flags)
    assert named in message and "expected" in message


def test_unparseable_argument_is_an_argparse_error(capsys, toy) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sim", "experts", "--task", "pick_box", "--episodes", "many"])
    assert exc.value.code == 2
    assert "--episodes" in capsys.readouterr().err


def test_render_writes_an_image_strip(capsys, toy, tmp_path) -> None:
    from PIL import Image

    out = tmp_path / "strip.png"
    r = run_json(capsys, "sim", "render", "--task", "pick_box", "--seed", "2", "--out", str(out), "--frames", "6",
                 "--columns", "3", "--width", "160", "--height", "120", "--json")
    assert r["success"] is True and r["frames"] == 6 and r["out"] == str(out)
    image = np.asarray(Image.open(out))
    assert image.shape == (2 * 120, 3 * 160, 3)
    first, last = image[20:120, :160], image[140:240, 320:480]
    assert np.abs(first.astype(int) - last.astype(int)).mean() > 1.0  # the arm moved between them


def test_render_video_when_a_writer_exists(capsys, toy, tmp_path) -> None:
    pytest.importorskip("cv2")
    video = tmp_path / "rollout.mp4"
    r = run_json(capsys, "sim", "render", "--task", "pick_box", "--seed", "2", "--out", str(tmp_path / "s.png"),
                 "--video", str(video), "--width", "160", "--height", "120", "--json")
    assert r["video"] == str(video)
    head = video.read_bytes()[:64]
    assert b"ftyp" in head  # an MP4 container


def test_render_unknown_camera_exits_2(capsys, toy, tmp_path) -> None:
    message = run_fails(capsys, "sim", "render", "--task", "pick_box", "--camera", "nope", "--out",
                        str(tmp_path / "s.png"))
    assert "nope" in message and "exterior" in message
    assert not (tmp_path / "s.png").exists()


def test_human_demo_release_format_and_sidecar(capsys, toy, tmp_path) -> None:
    pytest.importorskip("demodiffusion_core.sim.human")
    from demodiffusion_core.hand.io import load_release_npy

    out = tmp_path / "demo.npy"
    r = run_json(capsys, "sim", "human-demo", "--task", "pick_box", "--seed", "1", "--out", str(out), "--json")
    keypoints = np.load(out)
    assert keypoints.dtype == np.float64 and keypoints.ndim == 3 and keypoints.shape[1:] == (21, 3)
    assert r["frames"] == len(keypoints) > 30 and r["scene"] == str(tmp_path / "demo.scene.json")
    hand, report = load_release_npy(out)
    assert hand.num_frames == len(keypoints)
    scene = json.loads((tmp_path / "demo.scene.json").read_text())
    assert {"task", "seed", "layout", "params", "retarget_tool_offset"} <= set(scene)
    assert scene["task"] == "pick_box" and scene["seed"] == 1 and len(scene["retarget_tool_offset"]) == 3
    assert scene["layout"]["objects"][0]["pos"] == list(PickBox().nominal_layout().placement("box").pos)
    assert scene["invalid_keypoints"] == int(np.isnan(keypoints).any(axis=-1).sum())
    # the wrist starts near the robot's ready TCP, behind it by about the tool offset
    assert 0.05 < np.linalg.norm(scene["retarget_tool_offset"]) < 0.2
    again = tmp_path / "again.npy"
    run_json(capsys, "sim", "human-demo", "--task", "pick_box", "--seed", "1", "--out", str(again), "--json")
    np.testing.assert_array_equal(np.load(again), keypoints)  # same seed, same demo
    other = tmp_path / "other.npy"
    run_json(capsys, "sim", "human-demo", "--task", "pick_box", "--seed", "2", "--out", str(other), "--json")
    assert np.load(other).shape != keypoints.shape or not np.array_equal(np.load(other), keypoints, equal_nan=True)


def test_human_demo_clean_and_overrides(capsys, toy, tmp_path) -> None:
    pytest.importorskip("demodiffusion_core.sim.human")
    out = tmp_path / "clean.npy"
    run_json(capsys, "sim", "human-demo", "--task", "pick_box", "--out", str(out), "--clean",
             "--set", "lateral_offset=[0.01, 0.0]", "--json")
    scene = json.loads((tmp_path / "clean.scene.json").read_text())
    assert scene["params"]["noise_sigma_m"] == 0.0 and scene["params"]["lateral_offset"] == [0.01, 0.0]
    # One Panda tool offset for every human: the grasp-point override does not change it.
    assert scene["retarget_tool_offset"] == pytest.approx([0.0, 0.0, 0.12])
    assert scene["true_grasp_point"][0] == pytest.approx(0.01)
    assert scene["invalid_keypoints"] == 0 and np.isfinite(np.load(out)).all()
    message = run_fails(capsys, "sim", "human-demo", "--task", "pick_box", "--out", str(out), "--set", "bogus=1")
    assert "bogus" in message and "wrist_back" in message


def test_bench_sim_reports_the_three_rates() -> None:
    from bench import sim

    r = sim.run(repeats=1)
    assert r["raw_physics_steps_per_s"] > 0 and r["control_steps_per_s"] > 0
    # a control step runs 30 physics steps: it cannot be faster than 30 raw steps
    assert r["control_steps_per_s"] * r["substeps_per_control_step"] < 1.05 * r["raw_physics_steps_per_s"]
    assert set(r["render_frames_per_s"]) == {"exterior", "wrist", "exterior_shadows_on"}
    assert "sim" in sim.describe(r)
