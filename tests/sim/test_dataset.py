"""The pre-training dataset: files, manifest, seeds and streams, parallel runs, bad input."""
from __future__ import annotations

import json
import zlib

import numpy as np
import pytest

from app.cli import main  # first: it selects headless EGL before mujoco is imported
from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.sim.dataset import (
    FORMAT,
    FORMAT_VERSION,
    DatasetConfig,
    generate_dataset,
    load_episode,
    load_manifest,
    plan_jobs,
)
from demodiffusion_core.sim.episodes import (
    EpisodeJob,
    episode_layout,
    episode_seed_sequence,
    run_job,
    run_many,
)
from demodiffusion_core.sim.task import OBJECT_STATE_DIM, layout_from_dict
from demodiffusion_core.sim.tasks import TASK_CLASSES
from demodiffusion_core.version import code_version
from tests.sim.toy_task import BrokenExpert, PickBox

ARRAYS = {"q": (7,), "dq": (7,), "gripper_opening": (), "tcp_pose": (4, 4), "object_state": (OBJECT_STATE_DIM,),
          "actions": (8,), "executed_actions": (8,), "timestamps": ()}


@pytest.fixture
def toy(monkeypatch) -> PickBox:
    monkeypatch.setitem(TASK_CLASSES, PickBox.name, PickBox)
    return PickBox()


def test_cli_dataset_files_and_manifest(capsys, toy, tmp_path) -> None:
    out = tmp_path / "data"
    assert main(["sim", "dataset", "--episodes", "4", "--tasks", "pick_box", "--out", str(out), "--workers", "1",
                 "--noise-fraction", "0.5", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    manifest = load_manifest(out)
    assert manifest["format"] == FORMAT and manifest["format_version"] == FORMAT_VERSION
    counts = manifest["counts"]
    assert counts["attempted"] == r["attempted"] == 4
    assert counts["kept"] == r["kept"] == len(manifest["episodes"]) >= 1
    assert counts["kept"] + counts["failed"] == 4 and counts["per_task"]["pick_box"]["attempted"] == 4
    assert manifest["generation"]["spread"] == 2.0 and manifest["generation"]["tasks"] == ["pick_box"]
    assert manifest["code_version"] == code_version()  # the recorded package+commit
    files = sorted(p.name for p in (out / "episodes").iterdir())
    assert files == sorted(e["file"].split("/")[1] for e in manifest["episodes"])
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    for entry in manifest["episodes"]:
        ep = load_episode(out / entry["file"])
        n = entry["steps"]
        for key, shape in ARRAYS.items():
            assert ep[key].shape == (n, *shape), key
            assert np.isfinite(ep[key]).all(), key
        assert str(ep["task"]) == "pick_box" and str(ep["prompt"]) == "pick up the box"
        assert int(ep["seed"]) == entry["seed"] and entry["file"].endswith(f"-{entry['seed']:06d}.npz")
        assert float(ep["rate_hz"]) == 15.0
        layout = layout_from_dict(json.loads(str(ep["layout"])))
        assert len(layout.distractors) == int(ep["distractors"]) == entry["distractors"]
        assert layout == episode_layout(toy, entry["seed"], stream="train", spread=2.0,
                                        distractors=entry["distractors"])
        noisy = float(ep["action_noise_std"]) > 0
        assert noisy == (not np.allclose(ep["actions"], ep["executed_actions"]))
        # the kept episode really succeeds: the box ends above 10 cm
        assert ep["object_state"][-1, 2] > 0.09


def test_existing_dataset_is_refused_unless_overwritten(toy, tmp_path) -> None:
    config = DatasetConfig(episodes=1, workers=1)
    generate_dataset(tmp_path, config, tasks=[toy], progress=False)
    with pytest.raises(ValidationError, match="already holds a dataset"):
        generate_dataset(tmp_path, config, tasks=[toy], progress=False)
    (tmp_path / "notes.txt").write_text("mine")
    summary = generate_dataset(tmp_path, DatasetConfig(episodes=2, workers=1, seed=10), tasks=[toy],
                               overwrite=True, progress=False)
    manifest = load_manifest(tmp_path)
    assert manifest["generation"]["seed"] == 10 and summary.attempted == 2
    assert {e["seed"] for e in manifest["episodes"]} <= {10, 11}
    assert len(list((tmp_path / "episodes").iterdir())) == summary.kept
    assert (tmp_path / "notes.txt").read_text() == "mine"  # only the dataset's own files go


def test_parallel_generation_equals_serial(toy, tmp_path) -> None:
    config = dict(episodes=3, seed=3, noise_fraction=0.5)
    serial = generate_dataset(tmp_path / "a", DatasetConfig(workers=1, **config), tasks=[toy], progress=False)
    parallel = generate_dataset(tmp_path / "b", DatasetConfig(workers=2, **config), tasks=[toy], progress=False)
    assert serial.per_task == parallel.per_task
    a, b = load_manifest(tmp_path / "a"), load_manifest(tmp_path / "b")
    assert a["episodes"] == b["episodes"]
    for entry in a["episodes"]:
        ea, eb = load_episode(tmp_path / "a" / entry["file"]), load_episode(tmp_path / "b" / entry["file"])
        for key in ARRAYS:
            np.testing.assert_array_equal(ea[key], eb[key], err_msg=key)


def test_failures_are_counted_not_kept(monkeypatch, tmp_path) -> None:
    summary = generate_dataset(tmp_path, DatasetConfig(episodes=2, workers=1), tasks=[BrokenExpert()], progress=False)
    assert (summary.kept, summary.failed, summary.errors) == (0, 2, 2)
    manifest = load_manifest(tmp_path)
    assert manifest["episodes"] == [] and len(manifest["failures"]) == 2
    assert "this expert always fails" in manifest["failures"][0]["error"]


def test_eval_and_train_streams_never_share_a_layout(toy) -> None:
    seeds = range(30)
    evaluation = [episode_layout(toy, s, stream="eval", distractors=0) for s in seeds]
    train = [episode_layout(toy, s, stream="train", distractors=0) for s in seeds]
    eval_xy = {tuple(np.round(l.placement("box").pos, 12)) for l in evaluation}
    train_xy = {tuple(np.round(l.placement("box").pos, 12)) for l in train}
    assert len(eval_xy) == len(train_xy) == 30 and not eval_xy & train_xy
    assert episode_layout(toy, 4, stream="eval", distractors=0) == evaluation[4]  # reproducible
    # the streams differ in their spawn key, and so do the tasks
    eval_key = episode_seed_sequence("pick_box", 4, "eval").spawn_key
    assert eval_key != episode_seed_sequence("pick_box", 4, "train").spawn_key
    assert episode_seed_sequence("a", 4).spawn_key[1] == zlib.crc32(b"a")


def test_plan_deals_tasks_round_robin_with_seeded_extras(toy) -> None:
    other = PickBox()
    jobs = plan_jobs(DatasetConfig(episodes=400, seed=7, noise_fraction=0.25, noise_std=0.2), [toy, other])
    assert [j.task for j in jobs[:4]] == [toy, other, toy, other]
    assert [j.seed for j in jobs[:6]] == [7, 7, 8, 8, 9, 9]
    assert {j.stream for j in jobs} == {"train"} and {j.spread for j in jobs} == {2.0}
    assert {j.distractors for j in jobs} == {0, 1, 2, 3}
    noisy = np.mean([j.action_noise_std > 0 for j in jobs])
    assert 0.15 < noisy < 0.35 and {j.action_noise_std for j in jobs} == {0.0, 0.2}
    assert plan_jobs(DatasetConfig(episodes=400, seed=7, noise_fraction=0.25, noise_std=0.2), [toy, other]) == jobs


@pytest.mark.parametrize("field, value", [
    ("episodes", 0), ("episodes", -2), ("seed", -1), ("workers", 0), ("spread", 0.0),
    ("max_distractors", -1), ("noise_fraction", 1.5), ("noise_std", -0.1),
])
def test_bad_config_is_refused(field, value) -> None:
    with pytest.raises(ValidationError, match=field):
        DatasetConfig(**({"episodes": 1} | {field: value}))


@pytest.mark.parametrize("flags", [["--episodes", "0"], ["--episodes", "-1"], ["--episodes", "2", "--seed", "-5"]])
def test_cli_dataset_bad_arguments_exit_2(capsys, toy, tmp_path, flags) -> None:
    assert main(["sim", "dataset", "--out", str(tmp_path / "d"), *flags]) == 2
    assert "expected" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_folder_without_manifest_is_unfinished(tmp_path) -> None:
    with pytest.raises(DemoFormatError, match="unfinished"):
        load_manifest(tmp_path)


def test_run_many_keeps_job_order_and_checks_workers(toy) -> None:
    jobs = [EpisodeJob(toy, seed, distractors=0) for seed in (3, 1)]
    episodes = run_many(run_job, jobs, workers=1, progress=False)
    assert [e.seed for e in episodes] == [3, 1] and all(e.success for e in episodes)
    with pytest.raises(ValidationError, match="workers"):
        run_many(run_job, jobs, workers=0, progress=False)
