"""The robot registry behind the service: leases (one session per robot, 409 for the
others), the e-stop route (stops a running simulated rollout within a step, latches
until released), and what runs on a real robot."""
from __future__ import annotations

import time

import pytest

from server.errors import ConflictError, NotFoundError
from server.robots import RobotRegistry, RobotSpec, check_rollout


def test_one_session_per_robot_and_a_clear_conflict() -> None:
    registry = RobotRegistry()
    with registry.lease("sim", "teleop tab 1"):
        with pytest.raises(ConflictError, match="held by teleop tab 1"):
            registry.lease("sim", "rollout x")
    with registry.lease("sim", "rollout x") as lease:  # free again
        assert registry.status()[0]["holder"] == "rollout x" and lease.name == "sim"
    with pytest.raises(NotFoundError, match="--robot franka"):
        registry.lease("franka", "rollout y")


def test_estop_latches_until_released() -> None:
    registry = RobotRegistry()
    result = registry.estop("test")
    assert result == {"stopped": [], "latched": ["sim"]}
    with pytest.raises(ConflictError, match="e-stopped .test"):
        registry.lease("sim", "rollout x")
    registry.release_estop("sim")
    registry.lease("sim", "rollout x").release()


def test_real_robot_refuses_policies_and_unconfirmed_rollouts() -> None:
    registry = RobotRegistry((RobotSpec("franka", real=True, description="Franka FR3 at 10.0.0.2", connect=lambda: None),))
    with pytest.raises(ValueError, match="object_state"):
        check_rollout(registry, "franka", "demodiffusion", confirmed=True)
    with pytest.raises(ConflictError, match="confirmed: true"):
        check_rollout(registry, "franka", "kinematic", confirmed=False)
    check_rollout(registry, "franka", "kinematic", confirmed=True)
    check_rollout(registry, "sim", "demodiffusion", confirmed=False)


def test_api_stop_route_stops_a_running_rollout_and_refuses_new_ones(client, service, release_bytes) -> None:
    demo_id = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop").id
    with service.robots.lease("sim", "teleop tab 1"):
        r = client.post("/api/rollouts", json={"demo_id": demo_id, "method": "kinematic"})
        assert r.status_code == 409 and "teleop tab 1" in r.json()["detail"]
    r = client.post("/api/rollouts", json={"demo_id": demo_id, "method": "kinematic"})
    assert r.status_code == 202
    job_id = r.json()["job_id"]
    deadline = time.monotonic() + 60
    while service.get_job(job_id).progress < 0.05 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert service.robots.status()[0]["holder"].startswith("rollout ")
    r = client.post("/api/robot/stop")  # no body: the contract's e-stop call
    assert r.status_code == 200 and r.json() == {"stopped": ["sim"], "latched": ["sim"]}
    job = service.wait_job(job_id, timeout=60)
    assert job.state == "failed" and "EmergencyStopError" in job.error
    assert job.progress < 0.9  # it did not run to the end
    r = client.post("/api/rollouts", json={"demo_id": demo_id, "method": "kinematic"})
    assert r.status_code == 409 and "e-stopped" in r.json()["detail"]
    robots = client.get("/api/robots").json()
    assert robots[0]["name"] == "sim" and robots[0]["estopped"] and robots[0]["holder"] is None
    r = client.post("/api/robot/release", json={"robot": "sim"})
    assert r.status_code == 200 and not r.json()[0]["estopped"]
    r = client.post("/api/rollouts", json={"demo_id": demo_id, "method": "kinematic", "robot": "franka"})
    assert r.status_code == 404 and "--robot franka" in r.json()["detail"]


def test_rest_with_a_configured_franka_says_what_runs_on_it(make_service, release_bytes) -> None:
    """Refusals happen before anything connects: this Franka has no address."""
    from fastapi.testclient import TestClient

    from server.api import create_app

    def no_robot():  # noqa: ANN202
        raise AssertionError("a refused request must not connect to the robot")

    service = make_service(robots=(RobotSpec("franka", real=True, description="Franka at 10.0.0.2", connect=no_robot),))
    demo_id = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop").id
    with TestClient(create_app(service, token=None)) as client:
        robots = {r["name"]: r for r in client.get("/api/robots").json()}
        assert robots["franka"]["real"] and not robots["sim"]["real"]
        r = client.post("/api/rollouts", json={"demo_id": demo_id, "method": "demodiffusion", "robot": "franka",
                                               "confirmed": True})
        assert r.status_code == 422 and "object_state" in r.json()["detail"] and "kinematic" in r.json()["detail"]
        r = client.post("/api/rollouts", json={"demo_id": demo_id, "method": "kinematic", "robot": "franka"})
        assert r.status_code == 409 and "confirmed: true" in r.json()["detail"]
        assert service.list_rollouts() == []  # nothing was queued


def test_recover_needs_a_connected_real_robot(client) -> None:
    r = client.post("/api/robot/recover", json={"robot": "sim"})
    assert r.status_code == 409 and "not connected" in r.json()["detail"]
