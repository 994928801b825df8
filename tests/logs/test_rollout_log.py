"""A rollout's MCAP log: a short real sim rollout logged, read back with mcap's own
reader and with ours; a cancelled run; a killed process."""
from __future__ import annotations

import base64
import dataclasses
import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.logs.mcap_io import McapLogError, McapLogWriter, read_mcap
from demodiffusion_core.logs.rollout_log import (
    RolloutLogger,
    RolloutMetadata,
    camera_topic,
    log_path_for,
    read_rollout_log,
)
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.model import PandaModel, panda_urdf_path
from demodiffusion_core.rollout import ExecutorConfig, execute
from demodiffusion_core.sim.scene import POLICY_CAMERAS
from demodiffusion_core.sim.task import TaskEnv
from demodiffusion_core.version import code_version
from tests.conftest import clean_human_demo
from tests.policy.conftest import train_tiny_policy

FRAMES = 24  # demo frames kept: 23 control steps, re-plans at frames 0, 8, 16
IMAGE_EVERY = 4
REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def solver() -> IKSolver:
    return IKSolver()


@pytest.fixture(scope="module")
def bear(solver):
    task, human, demo = clean_human_demo("pick_bear", solver)
    r = demo.retargeted
    short = dataclasses.replace(demo, retargeted=dataclasses.replace(
        r, tcp_poses=r.tcp_poses[:FRAMES], opening=r.opening[:FRAMES], closed=r.closed[:FRAMES],
        degenerate=r.degenerate[:FRAMES], timestamps=r.timestamps[:FRAMES]))
    return task, human, short


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    return train_tiny_policy(tmp_path_factory.mktemp("policy"))


@pytest.fixture(scope="module")
def logged(bear, solver, tiny_checkpoint, tmp_path_factory):
    """One DemoDiffusion rollout (k = 0.4, tiny policy), logged with images every 4 steps."""
    task, human, demo = bear
    checkpoint, policy = tiny_checkpoint
    config = ExecutorConfig(method="demodiffusion", noise_level=0.4, seed=3)
    path = log_path_for(tmp_path_factory.mktemp("rollout"))
    env = TaskEnv(task, human.layout)
    events: list[tuple[str, int]] = []
    try:
        meta = RolloutMetadata.for_run(config, task=task.name, demo_id="demo-123", checkpoint=checkpoint,
                                       extra={"robot": "sim"})
        with RolloutLogger(path, metadata=meta, model=PandaModel(), env=env, demo=demo, hand=human.hand,
                           image_every=IMAGE_EVERY, chunk_size=16 * 1024) as logger:
            def on_step(obs):
                events.append(("step", len([e for e in events if e[0] == "step"])))
                logger.on_step(obs)

            def on_replan(record):
                events.append(("replan", record.frame))
                logger.on_replan(record)

            episode = execute(env, demo, config, policy, solver, on_step=on_step, on_replan=on_replan)
            logger.finish(episode)
        final_bodies = {name: env.body_pose(name) for name in _urdf_links()}
    finally:
        env.close()
    return path, episode, demo, human, meta, checkpoint, events, final_bodies


def _urdf_links() -> list[str]:
    return [link.get("name") for link in ET.parse(panda_urdf_path()).getroot().iter("link")]


def _mcap(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages: dict[str, list] = {}
        for schema, channel, message in reader.iter_messages():
            messages.setdefault(channel.topic, []).append((schema.name, message, json.loads(message.data)))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    return summary, messages, metadata, attachments


def test_topics_counts_and_schemas_with_the_mcap_reader(logged) -> None:
    path, episode, *_ = logged
    summary, messages, _, _ = _mcap(path)
    steps, replans = episode.steps, len(episode.replans)
    assert steps == FRAMES - 1 and replans == 3
    images = math.ceil((steps + 1) / IMAGE_EVERY)
    expected = {
        "/joint_states": ("demodiffusion.JointState", steps + 1),
        "/tf": ("foxglove.FrameTransforms", steps + 1),
        "/action": ("demodiffusion.Action", steps),
        "/plan": ("demodiffusion.Plan", replans),
        "/scene/hand": ("foxglove.SceneUpdate", steps + 1),
        "/scene/paths": ("foxglove.SceneUpdate", 1 + replans + 1),
        "/result": ("demodiffusion.Result", 1),
        **{camera_topic(c): ("foxglove.CompressedImage", images) for c in POLICY_CAMERAS},
    }
    got = {topic: (msgs[0][0], len(msgs)) for topic, msgs in messages.items()}
    assert got == expected
    assert {summary.channels[k].topic: v for k, v in summary.statistics.channel_message_counts.items()} == \
        {k: v[1] for k, v in expected.items()}
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    assert all(s.encoding == "jsonschema" and json.loads(s.data)["title"] == s.name for s in summary.schemas.values())
    assert len(summary.chunk_indexes) > 3  # streamed in small chunks
    # log times: wall clock at the start + simulation time, increasing on every topic
    for msgs in messages.values():
        times = [m.log_time for _, m, _ in msgs]
        assert times == sorted(times)
    joints = messages["/joint_states"]
    assert (joints[-1][1].log_time - joints[0][1].log_time) / 1e9 == pytest.approx(steps / 15.0, abs=1e-6)


def test_metadata_records(logged) -> None:
    path, episode, _, _, _, checkpoint, _, _ = logged
    _, _, metadata, attachments = _mcap(path)
    rollout = metadata["rollout"]
    assert rollout["method"] == "demodiffusion" and float(rollout["noise_level"]) == 0.4 and rollout["seed"] == "3"
    assert rollout["policy_hash"] == hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    assert rollout["code_version"] == code_version()
    assert rollout["demo_id"] == "demo-123" and rollout["task"] == "pick_bear" and rollout["extra.robot"] == "sim"
    assert rollout["horizon"] == "10" and rollout["open_loop"] == "8"
    result = {k: json.loads(v) for k, v in metadata["result"].items()}
    assert result["success"] == episode.success and result["steps"] == episode.steps and result["replans"] == 3
    assert "aborted" not in metadata
    assert set(attachments) == {"hand_keypoints.npy"}


def test_message_contents_against_the_episode_and_mujoco(logged) -> None:
    path, episode, demo, _, _, _, _, final_bodies = logged
    _, messages, _, _ = _mcap(path)
    joints = [d for _, _, d in messages["/joint_states"]]
    np.testing.assert_allclose([j["tcp_position"] for j in joints], episode.tcp_path, atol=1e-12)
    assert [j["step"] for j in joints] == list(range(episode.steps + 1))
    np.testing.assert_allclose([a["action"] for _, _, a in messages["/action"]],
                               np.concatenate([r.executed for r in episode.replans]))
    for (_, _, plan), record in zip(messages["/plan"], episode.replans):
        assert plan["frame"] == record.frame
        np.testing.assert_allclose(plan["retargeted"], record.retargeted)
        np.testing.assert_allclose(plan["refined"], record.refined)
    # /tf: every URDF link, parent robot_base; the last one matches MuJoCo's own bodies
    transforms = messages["/tf"][-1][2]["transforms"]
    assert sorted(t["child_frame_id"] for t in transforms) == sorted(_urdf_links())
    assert {t["parent_frame_id"] for t in transforms} == {"robot_base"}
    for t in transforms:
        body = final_bodies[t["child_frame_id"]]
        tr, rot = t["translation"], t["rotation"]
        np.testing.assert_allclose([tr["x"], tr["y"], tr["z"]], body[:3, 3], atol=1e-5)
        w, x, y, z = rot["w"], rot["x"], rot["y"], rot["z"]
        matrix = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                           [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                           [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(matrix, body[:3, :3], atol=1e-5)
    # the demo's retargeted TCP path and the executed one on /scene/paths
    entities = {e["id"]: e for _, _, u in messages["/scene/paths"] for e in u["entities"]}
    assert set(entities) == {"demo_retargeted", "executed", "plan_retargeted", "plan_refined"}
    points = lambda e: [[p["x"], p["y"], p["z"]] for p in e["lines"][0]["points"]]  # noqa: E731
    np.testing.assert_allclose(points(entities["demo_retargeted"]), demo.retargeted.tcp_poses[:, :3, 3])
    np.testing.assert_allclose(points(entities["executed"]), episode.tcp_path)
    assert len(points(entities["plan_refined"])) == 11  # q now + H = 10 actions
    assert messages["/result"][0][2]["success"] == episode.success


def test_images_are_the_policy_camera_views(logged, bear) -> None:
    path, _, demo, *_ = logged
    task, human, _ = bear
    _, messages, _, _ = _mcap(path)
    first = messages[camera_topic("exterior")][0][2]
    assert first["format"] == "jpeg" and first["frame_id"] == "camera_exterior"
    image = cv2.imdecode(np.frombuffer(base64.b64decode(first["data"]), np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert image.shape == (240, 320, 3)
    env = TaskEnv(task, human.layout)
    try:
        env.reset(demo.ik.joints.q[0])  # the state of the first image
        reference = env.robot.render("exterior", 320, 240)
    finally:
        env.close()
    assert np.abs(image.astype(float) - reference).mean() < 3.0  # JPEG at quality 80


def test_read_rollout_log_round_trip(logged) -> None:
    path, episode, demo, human, meta, *_ = logged
    log = read_rollout_log(path)
    assert log.complete and log.rollout == meta and log.aborted is None
    assert log.result is not None and log.result.success == episode.success and log.result.steps == episode.steps
    assert log.steps == episode.steps and len(log.times) == episode.steps + 1
    np.testing.assert_allclose(log.times, np.arange(episode.steps + 1) / 15.0, atol=1e-9)
    np.testing.assert_allclose(log.tcp_positions, episode.tcp_path)
    np.testing.assert_allclose(log.actions, np.concatenate([r.executed for r in episode.replans]))
    assert log.joint_positions.shape == (episode.steps + 1, 9)
    np.testing.assert_allclose(log.joint_positions[:, 7], 0.04 * log.gripper_opening)
    assert [p.frame for p in log.plans] == [0, 8, 16]
    np.testing.assert_allclose(log.plans[1].refined, episode.replans[1].refined)
    np.testing.assert_allclose(log.demo_tcp_path, demo.retargeted.tcp_poses[:, :3, 3])
    assert log.image_counts == {c: 6 for c in POLICY_CAMERAS} and log.image_count == 12
    assert log.tf_count == episode.steps + 1
    np.testing.assert_array_equal(log.hand_keypoints, human.hand.keypoints)


def test_on_replan_runs_before_its_actions(logged) -> None:
    events = logged[6]
    replans = [i for i, e in enumerate(events) if e[0] == "replan"]
    assert [events[i] for i in replans] == [("replan", 0), ("replan", 8), ("replan", 16)]
    steps_before = [sum(1 for e in events[:i] if e[0] == "step") for i in replans]
    assert steps_before == [1, 9, 17]  # the reset observation, then 8 steps per re-plan


class Cancelled(Exception):
    pass


def test_a_cancelled_run_stops_at_once_and_leaves_a_closed_log(bear, solver, tmp_path) -> None:
    task, human, demo = bear
    env = TaskEnv(task, human.layout)
    seen = []
    path = tmp_path / "r.mcap"
    try:
        with pytest.raises(Cancelled, match="job cancelled"):
            with RolloutLogger(path, metadata=RolloutMetadata("kinematic", 0.0, 0, task.name, "d"), env=env) as logger:
                def on_step(obs):
                    logger.on_step(obs)
                    seen.append(obs)
                    if len(seen) == 6:
                        raise Cancelled("job cancelled")

                execute(env, demo, ExecutorConfig(method="kinematic"), solver=solver, on_step=on_step,
                        on_replan=logger.on_replan)
    finally:
        env.close()
    assert len(seen) == 6  # no step after the exception
    log = read_rollout_log(path)
    assert log.complete and log.result is None and log.aborted == "Cancelled: job cancelled"
    assert log.steps == 5 and len(log.q) == 6
    assert log.metadata["aborted"]["steps"] == "5"


def test_misuse_is_a_clear_error(bear, solver, tmp_path) -> None:
    task, human, demo = bear
    meta = RolloutMetadata("kinematic", 0.0, 0, task.name, "d")
    with pytest.raises(ValidationError, match="method"):
        RolloutMetadata("teleport", 0.0, 0, task.name, "d")
    with pytest.raises(ValidationError, match="noise_level"):
        RolloutMetadata("demodiffusion", 1.5, 0, task.name, "d")
    with pytest.raises(ValidationError, match="render"):
        RolloutLogger(tmp_path / "a.mcap", metadata=meta, env=object(), image_every=2)
    env = TaskEnv(task, human.layout)
    try:
        with RolloutLogger(tmp_path / "b.mcap", metadata=meta, env=env) as logger:
            with pytest.raises(McapLogError, match="on_replan"):
                execute(env, demo, ExecutorConfig(method="kinematic"), solver=solver, on_step=logger.on_step)
    finally:
        env.close()
    with pytest.raises(McapLogError, match="already exists"):
        RolloutLogger(tmp_path / "b.mcap", metadata=meta)
    with McapLogWriter(tmp_path / "other.mcap") as w:  # an MCAP, but not a rollout log
        w.channel("/joint_states", "other.Joints", {"type": "object"})
        w.write("/joint_states", {"position": [0.0]}, log_time_ns=0)
    with pytest.raises(McapLogError, match="not a rollout log"):
        read_rollout_log(tmp_path / "other.mcap")


CHILD = """
import sys, time
import numpy as np
from demodiffusion_core.demo import retarget_to_robot
from demodiffusion_core.logs.rollout_log import RolloutLogger, RolloutMetadata
from demodiffusion_core.rollout import ExecutorConfig, execute
from demodiffusion_core.sim.human import HumanDemoParams, retarget_tool_offset, synthesize_demo
from demodiffusion_core.sim.task import TaskEnv
from demodiffusion_core.sim.tasks import make_task
from demodiffusion_core.types import RetargetParams

task = make_task("pick_bear")
params = HumanDemoParams().clean()
human = synthesize_demo(task, params, np.random.default_rng(0))
demo = retarget_to_robot(human.hand, RetargetParams(tool_offset=tuple(retarget_tool_offset(params))))
env = TaskEnv(task, human.layout)
with RolloutLogger(sys.argv[1], metadata=RolloutMetadata("kinematic", 0.0, 0, task.name, "crash"), env=env,
                   demo=demo, hand=human.hand, image_every=1, chunk_size=16 * 1024) as logger:
    def on_step(obs):
        logger.on_step(obs)
        time.sleep(0.02)  # a robot slower than the simulator: the parent kills it mid-run
    episode = execute(env, demo, ExecutorConfig(method="kinematic"), on_step=on_step, on_replan=logger.on_replan)
    logger.finish(episode)
print("finished")
"""


def test_a_killed_rollout_leaves_a_readable_log(tmp_path) -> None:
    """SIGKILL a logging rollout once its file has several chunks: everything up to the
    last flushed chunk reads back, with our reader and with mcap's stream reader."""
    path = tmp_path / "rollout.mcap"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], cwd=REPO_ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and child.poll() is None:
            if path.exists() and path.stat().st_size > 200_000:  # about 10 chunks of 16 KiB
                break
            time.sleep(0.01)
        assert child.poll() is None, f"the child ended before it was killed: {child.communicate()[1].decode()[-2000:]}"
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == -signal.SIGKILL
    log = read_rollout_log(path)
    assert not log.complete and log.result is None and log.aborted is None
    assert log.rollout is not None and log.rollout.demo_id == "crash"
    assert log.steps > 0 and len(log.q) in (log.steps, log.steps + 1) and len(log.plans) >= 1
    assert log.image_counts["exterior"] > 0
    # mcap's own stream reader: the same messages, then it stops at the cut (it reads
    # until a footer, which a killed writer never wrote)
    seen = 0
    stopped_at_cut = False
    try:
        for record in StreamReader(str(path)).records:
            seen += isinstance(record, Message)
    except Exception:  # noqa: BLE001 - EndOfFile, or a half-written record at the end
        stopped_at_cut = True
    assert stopped_at_cut and seen > 0
    assert seen == len(read_mcap(path).messages)
