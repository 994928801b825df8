"""The studio service drives the Franka through REST (`robot: "franka"`), against
franky-sim: a confirmed kinematic rollout of the first 45 frames of the real
closelaptop demo, logged to MCAP like a simulated one. Slow for the same reason as
test_franka_sim.py (franky-sim runs below real time on a loaded machine)."""
from __future__ import annotations

import io

import numpy as np
import pytest

pytest.importorskip("franky", reason="franky-control is not installed (the 'franky' extra)")

pytestmark = pytest.mark.slow


def test_a_confirmed_kinematic_rollout_on_the_franka_through_rest(franky_sim, real_demo_path, tmp_path) -> None:
    from fastapi.testclient import TestClient

    from demodiffusion_core.logs.rollout_log import read_rollout_log
    from server.api import create_app
    from server.robots import franka_spec
    from server.service import ServiceConfig, StudioService

    buf = io.BytesIO()
    np.save(buf, np.load(real_demo_path)[:45])
    service = StudioService(ServiceConfig(data_dir=tmp_path / "data", seed_examples=False,
                                          robots=(franka_spec(franky_sim, start_speed=0.5),)))
    service.start()
    try:
        demo_id = service.import_demo(buf.getvalue(), "closelaptop_first45.npy", "close_laptop").id
        with TestClient(create_app(service, token=None)) as client:
            r = client.post("/api/rollouts", json={"demo_id": demo_id, "method": "kinematic", "robot": "franka",
                                                   "confirmed": True})
            assert r.status_code == 202, r.text
            job = service.wait_job(r.json()["job_id"], timeout=600)
            assert job.state == "succeeded", job.error
            info = client.get(f"/api/rollouts/{r.json()['rollout_id']}").json()
            assert info["robot"] == "franka" and info["steps"] == 44
            log = read_rollout_log(service.rollout_mcap_path(info["id"]))
            assert len(log.q) == 45 and log.image_count == 0  # state only: no cameras on the robot
            statuses = {s["name"]: s for s in client.get("/api/robots").json()}
            assert statuses["franka"]["holder"] is None  # the lease was returned
    finally:
        service.close()
