"""Demos that make no physical sense, through the REST API: the impossible ones are
refused (422, the unit or distance named, nothing stored), a suspicious one only
unless force=true, and then it is stored with its warning."""
from __future__ import annotations

import io

import numpy as np
import pytest

from tests.server.conftest import snapshot


def npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def upload(client, data: bytes, **form):
    return client.post("/api/demos", files={"file": ("demo.npy", data)}, data={"task": "close_laptop"} | form)


@pytest.fixture(scope="module")
def real(real_demo_path) -> np.ndarray:
    return np.load(real_demo_path)


@pytest.mark.parametrize("case, transform, needle", [
    ("scaled by 1e6", lambda kp: kp * 1e6, "km"),
    ("int64 millimetres", lambda kp: np.round(kp * 1000).astype(np.int64), "millimetres"),
    ("shifted 5 m", lambda kp: kp + np.array([5.0, 0.0, 0.0]), "from the robot base"),
])
def test_impossible_demo_is_refused_even_when_forced(client, service, real, case, transform, needle) -> None:
    before = snapshot(service.storage.data_dir)
    for force in ("false", "true"):
        r = upload(client, npy(transform(real)), force=force)
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["error"] == "implausible_demo" and needle in body["detail"], body
    assert snapshot(service.storage.data_dir) == before


def test_random_bytes_get_a_format_message(client) -> None:
    r = upload(client, np.random.default_rng(0).bytes(2000))
    assert r.status_code == 422
    assert "not a keypoint file" in r.json()["detail"] and "allow_pickle" not in r.json()["detail"]


def test_one_frame_demo_says_so(client, real) -> None:
    r = upload(client, npy(real[:1]))
    assert r.status_code == 422 and "the demo has 1 frame" in r.json()["detail"], r.text


def test_out_of_reach_demo_needs_force_and_keeps_its_warning(client, service, real) -> None:
    far = real + np.array([0.9, 0.0, 0.0])  # a hand 1.5 m out: the right size, the right frame, out of reach
    before = snapshot(service.storage.data_dir)
    r = upload(client, npy(far))
    assert r.status_code == 422, r.text
    assert r.json()["error"] == "suspicious_demo" and "out of the robot's reach" in r.json()["detail"]
    assert "force=true" in r.json()["detail"]
    assert snapshot(service.storage.data_dir) == before
    r = upload(client, npy(far), force="true")
    assert r.status_code == 201, r.text
    info = client.get(f"/api/demos/{r.json()['id']}").json()
    assert len(info["warnings"]) == 1 and "out of the robot's reach" in info["warnings"][0]
    assert len(info["summary"]["unreachable_frames"]) > 141


def test_plausible_demo_has_no_warnings(client, real) -> None:
    r = upload(client, npy(real))
    assert r.status_code == 201
    assert client.get(f"/api/demos/{r.json()['id']}").json()["warnings"] == []


@pytest.mark.parametrize("query, needle", [("noise_level=nan", "not a finite number"),
                                          ("noise_level=inf", "not a finite number")])
def test_non_finite_noise_level(client, real, query, needle) -> None:
    demo_id = upload(client, npy(real)).json()["id"]
    r = client.get(f"/api/demos/{demo_id}/preview?{query}")
    assert r.status_code == 422 and needle in r.json()["detail"] and "less than or equal" not in r.json()["detail"]


def test_non_json_body(client) -> None:
    r = client.post("/api/rollouts", content=b"this is not json", headers={"content-type": "application/json"})
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert "not valid JSON" in detail and not detail.startswith("0:"), detail
