"""Teleoperation over REST on the simulated Panda: a stream of targets is the held
clutch, the dead-man stop, the e-stop, clear 4xx errors, and the episode it records.
These run the real 15 Hz loop in its thread, so they poll for states with a generous
deadline instead of asserting on timing."""
from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from demodiffusion_core.robot.model import PandaModel


def _poll(client, sid: str, predicate, timeout: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        info = client.get(f"/api/teleop/{sid}").json()
        if predicate(info) or time.monotonic() > deadline:
            return info
        time.sleep(0.05)


def _start(client, **body) -> str:
    r = client.post("/api/teleop", json={"mode": "gizmo", "robot": "sim", "task": "close_laptop"} | body)
    assert r.status_code == 201, r.text
    return r.json()["session_id"]


def _stream(client, sid: str, target: np.ndarray, seconds: float, gripper: float = 0.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        r = client.post(f"/api/teleop/{sid}/target", json={"tcp_pose": target.tolist(), "gripper": gripper})
        assert r.status_code == 200, r.text
        time.sleep(1 / 30)


def test_gizmo_session_follows_streamed_targets_then_dead_man_stop(client):
    sid = _start(client)
    info = client.get(f"/api/teleop/{sid}").json()
    assert info["state"] == "idle" and info["active"] and len(info["q"]) == 7
    start = np.array(info["tcp_pose"])
    target = start.copy()
    target[:3, 3] += [0.05, -0.03, -0.04]
    _stream(client, sid, target, 2.5)
    info = client.get(f"/api/teleop/{sid}").json()
    assert info["state"] == "engaged", info["message"]
    tcp = PandaModel().fk(np.array(info["q"])[None])[0]  # FK of the reported joints
    assert np.linalg.norm(tcp[:3, 3] - target[:3, 3]) < 0.01
    np.testing.assert_allclose(np.array(info["tcp_pose"]), tcp, atol=2e-3)
    # the targets stop: the dead-man stop brings zero velocity
    info = _poll(client, sid, lambda i: i["state"] == "deadman")
    assert info["state"] == "deadman" and "dead-man" in info["message"]
    q1 = np.array(info["q"])
    time.sleep(0.4)
    q2 = np.array(client.get(f"/api/teleop/{sid}").json()["q"])
    assert np.abs(q2 - q1).max() < 2e-3  # the arm stays still
    stopped = client.post(f"/api/teleop/{sid}/stop").json()
    assert stopped["state"] == "stopped" and not stopped["active"]
    episode = client.get(f"/api/episodes/{stopped['episode_id']}").json()
    assert episode["state"] == "finished" and episode["steps"] >= 30 and episode["mode"] == "gizmo"


def test_bad_requests_get_clear_errors(client):
    sid = _start(client)
    pose = np.array(client.get(f"/api/teleop/{sid}").json()["tcp_pose"])
    nan = pose.copy()
    nan[0, 3] = math.nan
    body = json.dumps({"tcp_pose": nan.tolist(), "gripper": 0})  # NaN literal: what a sloppy client sends
    r = client.post(f"/api/teleop/{sid}/target", content=body, headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["error"] and "tcp_pose" in r.json()["detail"]
    skew = pose.copy()
    skew[:3, :3] = skew[:3, :3] @ np.diag([1.0, 1.3, 1.0])
    r = client.post(f"/api/teleop/{sid}/target", json={"tcp_pose": skew.tolist(), "gripper": 0})
    assert r.status_code == 422 and "orthonormal" in r.json()["detail"]
    r = client.post(f"/api/teleop/{sid}/target", json={"tcp_pose": pose[:3].tolist(), "gripper": 0})
    assert r.status_code == 422 and "(4, 4)" in r.json()["detail"]
    r = client.post(f"/api/teleop/{sid}/target", json={"tcp_pose": pose.tolist(), "gripper": 2})
    assert r.status_code == 422 and "gripper" in r.json()["detail"]
    # a second session on the held robot names the holder
    r = client.post("/api/teleop", json={"mode": "gizmo", "robot": "sim", "task": "close_laptop"})
    assert r.status_code == 409 and sid in r.json()["detail"]
    assert client.post("/api/teleop", json={"mode": "gizmo", "robot": "nope", "task": "close_laptop"}).status_code == 404
    assert client.post("/api/teleop", json={"mode": "fly", "robot": "sim", "task": "close_laptop"}).status_code == 422
    assert client.post("/api/teleop", json={"mode": "gizmo", "robot": "sim", "task": "nope"}).status_code == 422
    for path in ("/api/teleop/tele-0123456789ab", "/api/teleop/tele-0123456789ab/stop"):
        r = client.get(path) if path.endswith("ab") else client.post(path)
        assert r.status_code == 404 and r.json()["error"] == "not_found"
    client.post(f"/api/teleop/{sid}/stop")
    r = client.post(f"/api/teleop/{sid}/target", json={"tcp_pose": pose.tolist(), "gripper": 0})
    assert r.status_code == 409 and "ended" in r.json()["detail"]
    # the robot is free again
    client.post(f"/api/teleop/{_start(client)}/stop")


def test_estop_stops_the_session_and_latches_the_robot(client):
    sid = _start(client)
    pose = np.array(client.get(f"/api/teleop/{sid}").json()["tcp_pose"])
    pose[:3, 3] += [0.08, 0.0, 0.0]
    _stream(client, sid, pose, 1.0)
    r = client.post("/api/robot/stop", json={"reason": "test"})
    assert r.status_code == 200 and "sim" in r.json()["stopped"]
    info = _poll(client, sid, lambda i: not i["active"])
    assert info["state"] == "estopped" and not info["active"] and "e-stop" in info["message"]
    episode = client.get(f"/api/episodes/{info['episode_id']}").json()
    assert episode["state"] == "finished" and episode["steps"] > 0  # nothing recorded is lost
    assert client.post("/api/teleop", json={"mode": "gizmo", "robot": "sim", "task": "close_laptop"}).status_code == 409
    client.post("/api/robot/release", json={"robot": "sim"})
    client.post(f"/api/teleop/{_start(client)}/stop")


def test_hand_session_follows_the_synthetic_operator_with_the_clutch(client):
    sid = _start(client, mode="hand")
    info = _poll(client, sid, lambda i: (i["hand_tracked"] or 0) > 5)
    assert info["state"] == "idle" and info["hand_tracked"] > 5  # tracked, but no clutch
    r = client.post(f"/api/teleop/{sid}/target", json={"tcp_pose": np.eye(4).tolist(), "gripper": 0})
    assert r.status_code == 409 and "hand mode" in r.json()["detail"]
    client.post(f"/api/teleop/{sid}/clutch", json={"held": True})
    info = _poll(client, sid, lambda i: i["state"] == "engaged" and i["steps"] > 40)
    assert info["state"] == "engaged", info["message"]
    assert np.linalg.norm(np.array(info["tcp_pose"])[:3, 3] - np.array(info["target"])[:3, 3]) < 0.05
    client.post(f"/api/teleop/{sid}/clutch", json={"held": False})
    assert _poll(client, sid, lambda i: i["state"] == "idle")["state"] == "idle"
    client.post(f"/api/teleop/{sid}/stop")


@pytest.fixture
def recorded_episode(client) -> str:
    sid = _start(client)
    pose = np.array(client.get(f"/api/teleop/{sid}").json()["tcp_pose"])
    pose[:3, 3] += [0.04, 0.0, -0.03]
    _stream(client, sid, pose, 1.5)
    return client.post(f"/api/teleop/{sid}/stop").json()["episode_id"]


def test_episodes_label_trim_mcap_delete(client, service, recorded_episode, tmp_path):
    from demodiffusion_core.logs.rollout_log import read_rollout_log

    eid = recorded_episode
    listed = client.get("/api/episodes").json()
    assert [e["id"] for e in listed] == [eid] and listed[0]["label"] is None and not listed[0]["in_dataset"]
    steps = listed[0]["steps"]
    r = client.patch(f"/api/episodes/{eid}", json={"label": "success", "trim": {"start": 3, "end": 2}})
    assert r.status_code == 200, r.text
    assert r.json()["label"] == "success" and r.json()["in_dataset"] and r.json()["trim"] == {"start": 3, "end": 2}
    assert client.patch(f"/api/episodes/{eid}", json={"trim": {"start": steps, "end": 0}}).status_code == 422
    assert client.patch(f"/api/episodes/{eid}", json={"label": "maybe"}).status_code == 422
    mcap = client.get(f"/api/episodes/{eid}/mcap")
    assert mcap.status_code == 200
    path = tmp_path / "e.mcap"
    path.write_bytes(mcap.content)
    log = read_rollout_log(path)
    assert log.complete and log.steps == steps and log.rollout.demo_id == eid
    assert dict(log.rollout.extra)["source"] == "teleop" and log.result is not None
    arrays = service.episodes.arrays(eid)
    assert len(arrays["actions"]) == steps - 5 and str(arrays["label"]) == "success"
    np.testing.assert_allclose(arrays["actions"], log.actions[3:steps - 2])  # the same commands in both
    assert client.delete(f"/api/episodes/{eid}").status_code == 204
    assert client.get(f"/api/episodes/{eid}").status_code == 404
    assert client.get(f"/api/episodes/{eid}/mcap").status_code == 404


def test_teleop_and_episode_routes_need_the_token_when_one_is_set(service):
    from fastapi.testclient import TestClient

    from server.api import create_app

    with TestClient(create_app(service, token="s3cret")) as c:
        for method, path in (("post", "/api/teleop"), ("get", "/api/teleop/tele-0123456789ab"),
                             ("post", "/api/teleop/tele-0123456789ab/target"), ("get", "/api/episodes"),
                             ("get", "/api/episodes/epi-0123456789ab/mcap")):
            r = getattr(c, method)(path)
            assert r.status_code == 401 and r.json()["error"] == "unauthorized", path
        r = c.get("/api/episodes", headers={"Authorization": "Bearer s3cret"})
        assert r.status_code == 200 and r.json() == []


def test_assist_refines_the_live_chunk_before_sending(client, service, tmp_path):
    """With noise_level k > 0 each engaged tick refines the (H, 8) retargeted chunk with
    the policy (the injected tiny one) and sends the refined chunk's first action."""
    from demodiffusion_core.logs.rollout_log import read_rollout_log

    sid = _start(client, noise_level=0.4)
    pose = np.array(client.get(f"/api/teleop/{sid}").json()["tcp_pose"])
    _stream(client, sid, pose, 1.5)
    info = client.post(f"/api/teleop/{sid}/stop").json()
    assert info["noise_level"] == 0.4 and info["plan_ms_mean"] is not None
    log = read_rollout_log(service.episodes.mcap_path(info["episode_id"]))
    assert log.rollout.method == "demodiffusion" and log.rollout.noise_level == 0.4
    refined = [p for p in log.plans if len(p.retargeted) == 10]  # engaged ticks
    assert refined, "no engaged tick"
    vmax = PandaModel().limits.velocity * 0.5  # the controller's engaged velocity limit
    for p in refined:
        assert not np.allclose(p.refined, p.retargeted)  # the policy changed the chunk
        np.testing.assert_allclose(p.executed[0, :7], np.clip(p.refined[0, :7], -vmax, vmax), atol=1e-9)
        assert p.executed[0, 7] == float(p.refined[0, 7] >= 0.5)


def test_a_session_reads_inactive_only_once_its_episode_is_stored(client, service, monkeypatch):
    """The e-stop ends the session in a worker thread; storing the episode is made slow
    here (0.5 s). A client that polls `active` must never see it false while the episode
    still reads "recording" (the race CI once caught in the test above)."""
    episodes = service.teleop.episodes
    store = episodes.finished

    def slow_store(*args, **kwargs):
        time.sleep(0.5)
        return store(*args, **kwargs)

    monkeypatch.setattr(episodes, "finished", slow_store)
    sid = _start(client)
    pose = np.array(client.get(f"/api/teleop/{sid}").json()["tcp_pose"])
    pose[:3, 3] += [0.05, 0.0, 0.0]
    _stream(client, sid, pose, 0.5)
    assert client.post("/api/robot/stop", json={"reason": "test"}).status_code == 200
    seen_active = 0
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        info = client.get(f"/api/teleop/{sid}").json()
        if not info["active"]:
            break
        seen_active += 1
        time.sleep(0.02)
    assert not info["active"] and seen_active > 0  # it was caught while ending
    assert client.get(f"/api/episodes/{info['episode_id']}").json()["state"] == "finished"
    client.post("/api/robot/release", json={"robot": "sim"})
