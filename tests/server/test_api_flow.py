"""The whole studio flow over HTTP (FastAPI TestClient), with the bundled policy:
import the real release demo, preview at k = 0, 0.3, 1, run a short sim rollout,
download its MCAP and read it back with the mcap library's own reader."""
from __future__ import annotations

import hashlib
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from mcap.reader import make_reader

from demodiffusion_core.policy.bundled import bundled_checkpoint_path
from demodiffusion_core.robot.model import PandaModel
from server.api import create_app
from tests.conftest import REAL_DEMO_FRAMES


@pytest.fixture
def bundled_client(make_service):
    service = make_service(bundled=True)
    with TestClient(create_app(service, token=None)) as c:
        yield c, service


def poll(client: TestClient, job_id: str, timeout: float = 120.0) -> list[dict]:
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        seen.append(job)
        if job["state"] in ("succeeded", "failed", "cancelled"):
            return seen
        time.sleep(0.05)
    pytest.fail(f"job {job_id} did not finish in {timeout} s: {seen[-1]}")


def test_release_demo_preview_rollout_and_mcap(bundled_client, release_bytes, tmp_path) -> None:
    client, service = bundled_client
    assert client.get("/api/health").json()["status"] == "ok"
    assert "close_laptop" in {t["name"] for t in client.get("/api/tasks").json()}

    # Import the real release demo.
    r = client.post("/api/demos", files={"file": ("closelaptop_righthand_3d_keypoints.npy", release_bytes)},
                    data={"task": "close_laptop", "prompt": "close the laptop"})
    assert r.status_code == 201, r.text
    demo_id = r.json()["id"]
    demo = client.get(f"/api/demos/{demo_id}").json()
    assert (demo["frames"], demo["source"], demo["task"]) == (REAL_DEMO_FRAMES, "release-npy", "close_laptop")
    assert [d["id"] for d in client.get("/api/demos").json()] == [demo_id]

    # Preview: k = 0 is the retargeted path exactly; it follows FK of the demo's IK joints.
    previews = {k: client.get(f"/api/demos/{demo_id}/preview", params={"noise_level": k, "seed": 1}).json()
                for k in (0.0, 0.3, 1.0)}
    p0 = previews[0.0]
    assert p0["refined_tcp"] == p0["retargeted_tcp"] and p0["refined_gripper"] == p0["retargeted_gripper"]
    retargeted = np.asarray(p0["retargeted_tcp"])
    assert retargeted.shape == (REAL_DEMO_FRAMES, 3) and p0["chunks"] == int(np.ceil((REAL_DEMO_FRAMES - 1) / 8))
    fk = PandaModel().fk(service.demo_data(demo_id).robot_demo.ik.joints.q)[:, :3, 3]
    np.testing.assert_array_equal(retargeted[0], fk[0])  # the robot starts at the IK of the first pose
    np.testing.assert_allclose(retargeted[::8], fk[::8], rtol=0, atol=1e-6)  # each chunk ends on the IK path
    assert np.linalg.norm(retargeted - fk, axis=1).max() < 0.01  # open-loop chunks track the IK path
    for k in (0.3, 1.0):
        p = previews[k]
        assert p["noise_level"] == k and p["retargeted_tcp"] == p0["retargeted_tcp"]
        refined = np.asarray(p["refined_tcp"])
        assert refined.shape == retargeted.shape and np.all(np.isfinite(refined))
        assert np.abs(refined - retargeted).max() > 1e-4, f"k={k} must change the path"
        assert all(0.0 <= g <= 1.0 for g in p["refined_gripper"])
    assert client.get(f"/api/demos/{demo_id}/preview", params={"method": "kinematic", "noise_level": 0.7}).json()[
        "noise_level"] == 0.0

    # A short rollout: trim the demo to 41 frames with an edit, then execute it.
    r = client.patch(f"/api/demos/{demo_id}", json={"trim_end": REAL_DEMO_FRAMES - 41})
    assert r.status_code == 200 and r.json()["frames"] == 41
    r = client.post("/api/rollouts", json={"demo_id": demo_id, "method": "demodiffusion", "noise_level": 0.3,
                                           "seed": 2, "robot": "sim"})
    assert r.status_code == 202, r.text
    job_id, rollout_id = r.json()["job_id"], r.json()["rollout_id"]
    seen = poll(client, job_id)
    assert seen[-1]["state"] == "succeeded", seen[-1]
    progress = [j["progress"] for j in seen]
    assert progress == sorted(progress) and progress[-1] == 1.0
    rollout = client.get(f"/api/rollouts/{rollout_id}").json()
    steps = 41 - 1
    assert (rollout["state"], rollout["steps"], rollout["job_id"]) == ("succeeded", steps, job_id)
    assert rollout["success"] in (True, False) and rollout["sim_steps_per_s"] > 0
    assert [x["id"] for x in client.get("/api/rollouts").json()] == [rollout_id]

    # Download the MCAP and read it with the mcap library.
    r = client.get(f"/api/rollouts/{rollout_id}/mcap")
    assert r.status_code == 200 and len(r.content) == rollout["mcap_bytes"]
    path = tmp_path / "download.mcap"
    path.write_bytes(r.content)
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    replans = int(np.ceil(steps / 8))
    assert counts["/joint_states"] == steps + 1 and counts["/tf"] == steps + 1
    assert counts["/action"] == steps and counts["/plan"] == replans
    assert {"/camera/exterior/image", "/camera/wrist/image", "/scene/hand", "/scene/paths", "/result"} <= set(counts)
    meta = metadata["rollout"]
    assert (meta["method"], float(meta["noise_level"]), int(meta["seed"]), meta["demo_id"], meta["task"]) == (
        "demodiffusion", 0.3, 2, demo_id, "close_laptop")
    assert meta["policy_hash"] == hashlib.sha256(bundled_checkpoint_path().read_bytes()).hexdigest()
    assert meta["code_version"]

    # Deleting the demo keeps the rollout and its log.
    assert client.delete(f"/api/demos/{demo_id}").status_code == 204
    assert client.get(f"/api/demos/{demo_id}").status_code == 404
    assert client.get(f"/api/rollouts/{rollout_id}/mcap").content == r.content


@pytest.mark.slow  # about 25 s on 2 shared cores: nine demos are synthesized and retargeted
def test_first_start_seeds_the_examples_in_the_background(make_service) -> None:
    """The example demos (real release demo + one synthetic per task) are made by a job
    on first start; the API answers while it runs; a second start does not redo them."""
    from demodiffusion_core.sim.tasks import TASK_CLASSES

    service = make_service(seed_examples=True)
    with TestClient(create_app(service, token=None)) as client:
        start = time.perf_counter()
        assert client.get("/api/health").status_code == 200
        assert time.perf_counter() - start < 2.0
        jobs = client.get("/api/jobs").json()
        assert [j["kind"] for j in jobs] == ["seed-examples"]
        assert poll(client, jobs[0]["id"], timeout=180)[-1]["state"] == "succeeded"
        demos = client.get("/api/demos").json()
    assert len(demos) == 1 + len(TASK_CLASSES)
    assert sorted(d["task"] for d in demos if d["source"] == "simulated") == sorted(TASK_CLASSES)
    assert [d["frames"] for d in demos if d["source"] == "release-npy"] == [REAL_DEMO_FRAMES]
    data_dir = service.storage.data_dir
    service.close()
    again = make_service(seed_examples=True, data_dir=data_dir)
    assert [j.kind for j in again.list_jobs()] == ["seed-examples"] and len(again.list_demos()) == len(demos)
