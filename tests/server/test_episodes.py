"""Teleop episodes are data: a session recorded on the simulated Panda, labelled and
trimmed in the episode store, read by the training data loader in the dataset format,
and trained on for a few steps with the tiny config (also as a fine-tune of a
checkpoint). The arrays are checked against the MCAP log of the same session."""
from __future__ import annotations

import json

import numpy as np
import pytest

from demodiffusion_core.logs.rollout_log import read_rollout_log
from demodiffusion_core.teleop.controller import OperatorInput, TeleopController
from demodiffusion_core.teleop.loop import TeleopLoop
from demodiffusion_core.teleop.recorder import EpisodeInfo, EpisodeRecorder
from server.episodes import EpisodePatch, EpisodeStore, EpisodeTrim
from server.errors import ConflictError, NotFoundError

STEPS = 40


def _record(store: EpisodeStore, task_name: str = "close_laptop") -> str:
    """A 40-step gizmo session (the target 6 cm away, gripper closing halfway), recorded."""
    from demodiffusion_core.sim.task import TaskEnv, layout_to_dict
    from demodiffusion_core.sim.tasks import make_task

    task = make_task(task_name)
    env = TaskEnv(task, task.nominal_layout())
    eid, folder = store.create(session_id="tele-0123456789ab", mode="gizmo", robot="sim", task=task.name,
                               prompt=task.prompt, noise_level=0.0)
    clock = [0.0]
    obs = env.reset()
    recorder = EpisodeRecorder(folder, EpisodeInfo(eid, task.name, task.prompt, json.dumps(layout_to_dict(env.layout)),
                                                   "gizmo", "sim"), obs)
    loop = TeleopLoop(env, TeleopController(), obs, on_step=recorder.on_step, clock=lambda: clock[0])
    target = np.array(obs.robot.tcp_pose)
    target[:3, 3] += [0.06, 0.0, -0.03]
    try:
        for i in range(STEPS):
            loop.controller.push(OperatorInput(target, float(i >= STEPS // 2), clock[0]))
            loop.step_once()
            clock[0] += 1 / 15
        summary = recorder.finish(env.success())
    finally:
        env.close()
    store.finished(eid, state="finished", steps=summary["steps"], seconds=summary["seconds"], sim_success=False)
    return eid


@pytest.fixture
def store(tmp_path) -> EpisodeStore:
    s = EpisodeStore(tmp_path / "data")
    s.open()
    return s


def test_recorded_arrays_match_the_log_and_the_dataset_format(store):
    eid = _record(store)
    arrays = store.arrays(eid)
    log = read_rollout_log(store.root / eid / "episode.mcap")
    assert len(arrays["actions"]) == log.steps == STEPS
    np.testing.assert_allclose(arrays["actions"], log.actions)
    np.testing.assert_allclose(arrays["q"], log.q[:-1])  # the observation before each action
    assert arrays["actions"][STEPS // 2:, 7].min() == 1.0 and arrays["actions"][:STEPS // 2, 7].max() == 0.0
    for key, shape in {"q": (7,), "dq": (7,), "gripper_opening": (), "tcp_pose": (4, 4), "object_state": (11,),
                       "actions": (8,), "executed_actions": (8,), "timestamps": ()}.items():
        assert arrays[key].shape == (STEPS,) + shape, key
    assert str(arrays["source"]) == "teleop" and int(arrays["format_version"]) == 1
    assert np.all(np.diff(arrays["timestamps"]) > 0)


def test_label_trim_then_train_a_few_steps(store, tmp_path):
    from demodiffusion_core.policy.config import get_config
    from demodiffusion_core.policy.data import load_windows
    from demodiffusion_core.policy.train import train
    from tests.policy.conftest import HashingEncoder

    eid = _record(store)
    failed = _record(store)
    store.patch(failed, EpisodePatch(label="failure"))
    info = store.patch(eid, EpisodePatch(label="success", trim=EpisodeTrim(start=4, end=6)))
    assert info.in_dataset and info.label == "success" and not store.get(failed).in_dataset
    manifest = json.loads((store.dataset_dir / "manifest.json").read_text())
    assert [e["id"] for e in manifest["episodes"]] == [eid] and [e["id"] for e in manifest["excluded"]] == [failed]
    windows = load_windows(store.dataset_dir, horizon=10, n_obs_steps=2)
    assert len(windows) == STEPS - 10  # only the success, trimmed
    full = store.arrays(eid, trim=False)
    np.testing.assert_allclose(windows.actions[:, 0], full["actions"][4:STEPS - 6])
    assert windows.prompts == ("close the laptop",)
    result = train(get_config("tiny").with_(train_steps=3), store.dataset_dir, tmp_path / "teleop.ckpt",
                   encoder=HashingEncoder())
    assert (tmp_path / "teleop.ckpt").is_file() and np.isfinite(result.final_loss)
    # and as a fine-tune of that checkpoint (the lead's `train --init`)
    tuned = train(get_config("tiny").with_(train_steps=2), store.dataset_dir, tmp_path / "tuned.ckpt",
                  encoder=HashingEncoder(), init=tmp_path / "teleop.ckpt")
    assert np.isfinite(tuned.final_loss)


def test_bad_edits_are_refused_and_change_nothing(store):
    eid = _record(store)
    before = (store.root / eid / "episode.json").read_bytes()
    with pytest.raises(Exception, match="at least 2 steps"):
        store.patch(eid, EpisodePatch(trim=EpisodeTrim(start=30, end=9)))
    assert (store.root / eid / "episode.json").read_bytes() == before
    with pytest.raises(NotFoundError):
        store.get("epi-0123456789ab")
    with pytest.raises(Exception, match="valid id"):
        store.get("../../etc")
    recording, _ = store.create(session_id="tele-0123456789ab", mode="gizmo", robot="sim", task="close_laptop",
                                prompt="close the laptop", noise_level=0.0)
    with pytest.raises(ConflictError):
        store.delete(recording)
    with pytest.raises(ConflictError):
        store.patch(recording, EpisodePatch(label="success"))


def test_an_episode_left_recording_by_a_crash_keeps_its_steps(store, tmp_path):
    eid = _record(store)
    meta = json.loads((store.root / eid / "episode.json").read_text())
    (store.root / eid / "episode.json").write_text(json.dumps(meta | {"state": "recording"}))
    reopened = EpisodeStore(tmp_path / "data")
    reopened.open()
    info = reopened.get(eid)
    assert info.state == "interrupted" and info.steps == STEPS and "kept" in info.error
