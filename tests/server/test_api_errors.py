"""Bad requests: each gets a 4xx JSON body that says what was wrong, after which the
server is healthy and nothing stored has changed (files and index rows compared)."""
from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.api import create_app
from server.service import ServiceConfig, StudioService
from tests.server.conftest import snapshot


def npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


@pytest.fixture(scope="module")
def stocked(tmp_path_factory, tiny_policy, release_bytes):
    """One service for every bad request (each must leave it unchanged): one imported
    demo, a small upload limit."""
    service = StudioService(ServiceConfig(data_dir=tmp_path_factory.mktemp("errors") / "data", seed_examples=False,
                                          max_upload_bytes=400_000), policy=tiny_policy)
    service.start()
    info = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop")
    try:
        with TestClient(create_app(service, token=None)) as client:
            yield client, service, info.id
    finally:
        service.close()


def upload(client: TestClient, data: bytes, name: str = "demo.npy", task: str = "close_laptop"):
    return client.post("/api/demos", files={"file": (name, data)}, data={"task": task})


def good_keypoints(release_bytes: bytes) -> np.ndarray:
    return np.load(io.BytesIO(release_bytes))


BAD_REQUESTS = {
    "noise level 1.5": (lambda c, i, rb: c.get(f"/api/demos/{i}/preview", params={"noise_level": 1.5}), 422, "noise_level"),
    "noise level -0.1": (lambda c, i, rb: c.get(f"/api/demos/{i}/preview", params={"noise_level": -0.1}), 422, "noise_level"),
    "unknown method": (lambda c, i, rb: c.get(f"/api/demos/{i}/preview", params={"method": "magic"}), 422, "method"),
    "unknown demo": (lambda c, i, rb: c.get("/api/demos/demo-0123456789ab"), 404, "does not exist"),
    "unknown demo preview": (lambda c, i, rb: c.get("/api/demos/demo-0123456789ab/preview"), 404, "does not exist"),
    "../ id": (lambda c, i, rb: c.get("/api/demos/..%2F..%2Findex.sqlite"), (404, 422), ""),
    "../ id delete": (lambda c, i, rb: c.delete("/api/demos/..%2Fdemos"), (404, 422), ""),
    "../ rollout mcap": (lambda c, i, rb: c.get("/api/rollouts/..%2F..%2Findex.sqlite/mcap"), (404, 422), ""),
    "dotted id": (lambda c, i, rb: c.get("/api/demos/...%2E"), 422, "demo_id"),
    "id with backslash": (lambda c, i, rb: c.patch("/api/demos/..%5C..%5Cx", json={}), 422, "demo_id"),
    "unknown job": (lambda c, i, rb: c.get("/api/jobs/job-0123456789ab"), 404, "does not exist"),
    "unknown rollout": (lambda c, i, rb: c.get("/api/rollouts/roll-0123456789ab/mcap"), 404, "does not exist"),
    "unknown route": (lambda c, i, rb: c.get("/api/nothing-here"), 404, "no such route"),
    "corrupt npy": (lambda c, i, rb: upload(c, b"\x93NUMPY garbage that is not an array"), 422, "not a readable .npy"),
    "inf npy": (lambda c, i, rb: upload(c, npy(np.where(np.arange(3) == 1, np.inf, good_keypoints(rb))),), 422,
                "infinite value"),
    "all-NaN npy": (lambda c, i, rb: upload(c, npy(np.full((40, 21, 3), np.nan))), 422, "every keypoint is invalid"),
    "wrong shape npy": (lambda c, i, rb: upload(c, npy(np.zeros((40, 20, 3)))), 422, "expected (T, 21, 3)"),
    "npz lacking keys": (lambda c, i, rb: upload(c, _npz(keypoints=np.zeros((4, 21, 3))), "x.npz"), 422, "missing key"),
    "unknown task": (lambda c, i, rb: upload(c, rb, task="juggle"), 422, "expected one of"),
    "missing file": (lambda c, i, rb: c.post("/api/demos", data={"task": "close_laptop"}), 422, "file"),
    "oversized upload": (lambda c, i, rb: upload(c, b"\0" * 600_000), 413, "limit"),
    "oversized streamed upload": (lambda c, i, rb: c.post("/api/demos", content=(b"\0" * 65536 for _ in range(12)),
                                                         headers={"content-type": "multipart/form-data; boundary=x"}),
                                  413, "limit"),
    "trim leaves nothing": (lambda c, i, rb: c.patch(f"/api/demos/{i}", json={"trim_start": 200, "trim_end": 81}), 422,
                            "at least 2 frames"),
    "bad edit value": (lambda c, i, rb: c.patch(f"/api/demos/{i}", json={"close_threshold": 3}), 422, "close_threshold"),
    "nudge out of range": (lambda c, i, rb: c.patch(f"/api/demos/{i}", json={"nudge": [5, 0, 0]}), 422, "nudge"),
    "rollout k=0 demodiffusion": (lambda c, i, rb: c.post("/api/rollouts", json={"demo_id": i, "noise_level": 0.0}), 422,
                                  "0 < k < 1"),
    "rollout unknown demo": (lambda c, i, rb: c.post("/api/rollouts", json={"demo_id": "demo-0123456789ab"}), 404,
                             "does not exist"),
    "rollout unknown robot": (lambda c, i, rb: c.post("/api/rollouts", json={"demo_id": i, "robot": "ur5"}), 422, "robot"),
    "simulated unknown task": (lambda c, i, rb: c.post("/api/demos/simulated", json={"task": "juggle"}), 422, "juggle"),
    "simulated negative seed": (lambda c, i, rb: c.post("/api/demos/simulated", json={"task": "pick_bear", "seed": -1}),
                                422, "seed"),
    "bad rig json": (lambda c, i, rb: c.post("/api/rigs", files={"file": ("rig.json", b"{\"cameras\": 3}")}), 422, "cameras"),
    "unknown rig for videos": (lambda c, i, rb: c.post("/api/demos/from-videos", files=[("videos", ("cam1.mp4", b"x"))],
                                                       data={"rig_id": "rig-0123456789ab", "task": "close_laptop"}),
                               404, "does not exist"),
    "method not allowed": (lambda c, i, rb: c.put("/api/demos"), 405, "Method Not Allowed"),
}


def _npz(**arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    assert zipfile.is_zipfile(io.BytesIO(buf.getvalue()))
    return buf.getvalue()


@pytest.mark.parametrize("case", list(BAD_REQUESTS))
def test_bad_request_is_refused_and_changes_nothing(stocked, release_bytes, case) -> None:
    client, service, demo_id = stocked
    request, status, needle = BAD_REQUESTS[case]
    before = snapshot(service.storage.data_dir)
    r = request(client, demo_id, release_bytes)
    assert r.status_code in (status if isinstance(status, tuple) else (status,)), r.text
    body = r.json()
    assert set(body) == {"error", "detail"} and body["error"] and needle in body["detail"], body
    assert client.get("/api/health").json()["status"] == "ok"
    assert snapshot(service.storage.data_dir) == before


def test_cancelling_a_finished_job_conflicts(stocked) -> None:
    client, service, _ = stocked
    job = client.post("/api/demos/simulated", json={"task": "pick_bear", "seed": 3}).json()
    assert service.wait_job(job["id"]).state == "succeeded"
    before = snapshot(service.storage.data_dir)
    r = client.delete(f"/api/jobs/{job['id']}")
    assert r.status_code == 409 and "already succeeded" in r.json()["detail"]
    assert snapshot(service.storage.data_dir) == before


@pytest.fixture
def locked(make_service):
    service = make_service()
    with TestClient(create_app(service, token="s3cret-token")) as client:
        yield client, service


@pytest.mark.parametrize("path", ["/api/health", "/api/demos", "/openapi.json", "/docs", "/", "/static/index.html",
                                  "/api/demos/demo-0123456789ab/preview?noise_level=1.5"])
def test_token_is_required_on_every_route(locked, path) -> None:
    client, service = locked
    before = snapshot(service.storage.data_dir)
    r = client.get(path)
    assert r.status_code == 401 and r.json()["error"] == "unauthorized" and "token" in r.json()["detail"]
    assert client.get(path, headers={"Authorization": "Bearer wrong"}).status_code == 401
    assert client.get(path, params={"token": "s3cret-tokeN"}).status_code == 401
    assert client.get("/api/health", headers={"Authorization": "Bearer s3cret-token"}).status_code == 200
    assert snapshot(service.storage.data_dir) == before


def test_token_accepted_as_bearer_or_query(locked, release_bytes) -> None:
    client, _ = locked
    assert client.get("/api/demos", headers={"Authorization": "Bearer s3cret-token"}).json() == []
    assert client.get("/api/tasks", params={"token": "s3cret-token"}).status_code == 200
    r = client.post("/api/demos?token=s3cret-token", files={"file": ("d.npy", release_bytes)}, data={"task": "close_laptop"})
    assert r.status_code == 201
    assert "/openapi.json?token=s3cret-token" in client.get("/docs", params={"token": "s3cret-token"}).text


def test_off_loopback_host_gets_a_token() -> None:
    from app.commands.studio import is_loopback, resolve_token

    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    assert resolve_token("127.0.0.1", None) == (None, False)
    token, generated = resolve_token("0.0.0.0", None)
    assert generated and len(token) >= 24
    assert resolve_token("0.0.0.0", "given") == ("given", False)


def test_cors_closed_by_default_and_opt_in(make_service) -> None:
    service = make_service()
    preflight = {"Origin": "http://evil.example", "Access-Control-Request-Method": "GET"}
    with TestClient(create_app(service, token=None)) as client:
        r = client.options("/api/health", headers=preflight)
        assert "access-control-allow-origin" not in r.headers
        assert "access-control-allow-origin" not in client.get("/api/health", headers={"Origin": "http://evil.example"}).headers
    with TestClient(create_app(service, token=None, cors_origins=["http://studio.example"])) as client:
        r = client.get("/api/health", headers={"Origin": "http://studio.example"})
        assert r.headers["access-control-allow-origin"] == "http://studio.example"
        assert "access-control-allow-origin" not in client.get("/api/health", headers={"Origin": "http://evil.example"}).headers


def test_landing_page_without_static_files(client) -> None:
    r = client.get("/")
    assert r.status_code == 200
    if r.headers["content-type"].startswith("application/json"):
        assert r.json()["docs"] == "/docs"
    else:
        assert "<html" in r.text.lower()
