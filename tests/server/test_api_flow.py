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
from demodiffusion_core.sim.scene import CAPTURE_CAMERAS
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


def test_rig_calibration_job_from_rendered_board_views(client, service) -> None:
    """Two cameras see a ChArUco board in 10 poses (ground-truth renders); the
    calibration job stores a rig whose camera poses match the truth."""
    import json

    import cv2

    from demodiffusion_core.capture.charuco import BoardViewRenderer
    from tests.capture.test_calibration import RIG_BOARD, SIZE, board_world_poses, rig_truth

    truth = rig_truth()[:2]
    boards = board_world_poses(RIG_BOARD, 10, seed=11)
    files = []
    for cam in truth:
        renderer = BoardViewRenderer(RIG_BOARD, cam.K, cam.dist, SIZE, supersample=2)
        for j, T in enumerate(boards):
            ok, png = cv2.imencode(".png", cv2.cvtColor(renderer.render(cam.T_cam_world @ T), cv2.COLOR_RGB2BGR))
            files.append(("images", (f"{cam.name}__v{j:02d}.png", png.tobytes())))
    board = {"squares": list(RIG_BOARD.squares), "square_size": RIG_BOARD.square_size,
             "marker_size": RIG_BOARD.marker_size, "dictionary": RIG_BOARD.dictionary}
    r = client.post("/api/rigs/calibrate", files=files,
                    data={"board": json.dumps(board), "name": "two cams", "T_world_board": json.dumps(boards[0].tolist())})
    assert r.status_code == 202, r.text
    job = poll(client, r.json()["id"], timeout=120)[-1]
    assert job["state"] == "succeeded", job
    rig = client.get(f"/api/rigs/{job['result']['rig_id']}").json()
    assert rig["cameras"] == ["cam0", "cam1"] and rig["name"] == "two cams" and rig["report"]["rms_px"] < 1.0
    for cam, got in zip(truth, rig["rig"]["cameras"]):
        T = np.asarray(got["T_world_cam"])
        assert np.linalg.norm(T[:3, 3] - cam.T_world_cam[:3, 3]) < 0.02
        angle = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3].T @ cam.T_world_cam[:3, :3]) - 1) / 2, -1, 1)))
        assert angle < 1.0
    bad = client.post("/api/rigs/calibrate", files=files[:1], data={"board": "{\"squares\": 3}"})
    assert bad.status_code == 422 and "board" in bad.json()["detail"]


def test_demo_from_two_videos_with_mediapipe(client, service, tmp_path) -> None:
    """MediaPipe end to end through the service: two parallel downward cameras 0.16 m
    apart (f = 600 px) film a drawn hand at a disparity of 160 px, so the hand lies
    f B / d = 0.6 m below them, at z = 0.3 m in the robot frame (and about 9 cm across,
    a human hand's size: the plausibility check refuses a giant)."""
    import json

    import cv2

    from bench.mediapipe import drawn_hand
    from demodiffusion_core.capture.rig import Camera, CameraRig

    f, baseline, disparity, height = 600.0, 0.16, 160.0, 0.9
    cams = []
    for name, x in (("c0", -baseline / 2), ("c1", baseline / 2)):
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down
        T[:3, 3] = [0.5 + x, 0.0, height]
        cams.append(Camera(name, 640, 480, [[f, 0, 319.5], [0, f, 239.5], [0, 0, 1]], np.zeros(5), T))
    rig = client.post("/api/rigs", files={"file": ("rig.json", json.dumps(CameraRig(tuple(cams)).to_dict()).encode())})
    assert rig.status_code == 201, rig.text
    videos = []
    for name, shift in (("c0", disparity / 2), ("c1", -disparity / 2)):
        path = tmp_path / f"{name}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (640, 480))
        for i in range(8):
            image, _ = drawn_hand(scale=0.7, center=(320 + shift + 3 * i, 300))
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        writer.release()
        videos.append(("videos", (f"{name}.avi", path.read_bytes())))
    r = client.post("/api/demos/from-videos", files=videos, data={"rig_id": rig.json()["id"], "task": "close_laptop"})
    assert r.status_code == 202, r.text
    job = poll(client, r.json()["id"], timeout=120)[-1]
    assert job["state"] == "succeeded", job.get("error")
    demo = client.get(f"/api/demos/{job['result']['demo_id']}").json()
    assert demo["source"] == "videos" and demo["frames"] == 8
    data = service.demo_data(demo["id"])
    assert data.rig is not None and data.rig.names == ("c0", "c1")
    z = data.hand.keypoints[..., 2][data.hand.valid]
    assert np.median(z) == pytest.approx(height - f * baseline / disparity, abs=0.1)
    folder = service.storage.folder("demos", demo["id"])
    assert sorted(p.name for p in (folder / "videos").iterdir()) == ["c0.video", "c1.video"]
    assert not (service.storage.data_dir / "uploads" / r.json()["id"]).exists()


def test_a_simulated_demo_is_recorded_by_the_capture_rig(service) -> None:
    job = service.wait_job(service.create_simulated_demo("close_laptop", 2).id)
    assert job.state == "succeeded", job.error
    data = service.demo_data(job.result["demo_id"])
    assert data.rig is not None and data.rig.names == CAPTURE_CAMERAS
    # Triangulated from noisy, outlier-ridden views: some keypoints are invalid (NaN), none zero.
    valid = np.asarray(data.hand.valid)
    assert 0.8 < valid.mean() < 1.0
    assert not np.any(np.all(np.asarray(data.hand.keypoints)[valid] == 0.0, axis=-1))
