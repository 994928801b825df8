"""A demo's scene placement (`DemoEdits.scene`, `server.scenes`): validated, stored as a
non-destructive edit, used by every use of the demo (preview state, rollout scene and
its MCAP world, the studio's layout), fitted through the REST route, and given to the
bundled real demo when the examples are made."""
from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.api import create_app
from server.schemas import DemoEdits, DemoEditsPatch
from tests.server.conftest import snapshot

PLACED = {"laptop": {"xyz": [0.60, 0.05, 0.0], "yaw_deg": 8.0}}


@pytest.fixture
def real_demo(service, release_bytes) -> str:
    return service.import_demo(release_bytes, "closelaptop_righthand_3d_keypoints.npy", "close_laptop").id


def _laptop(layout: dict) -> dict:
    return next(p for p in layout["objects"] if p["name"] == "laptop")


def test_a_placement_is_an_edit_every_use_of_the_demo_builds_the_scene_from(service, real_demo, tmp_path) -> None:
    from demodiffusion_core.logs.rollout_log import read_rollout_log
    from server.schemas import RolloutRequest

    nominal = service.demo_data(real_demo).layout
    before_state = service._initial_scene_state(service._derive(real_demo, service.get_demo(real_demo).edits))[0]
    info = service.edit_demo(real_demo, DemoEditsPatch(scene=PLACED))
    assert info.edits.scene["laptop"].yaw_deg == 8.0
    data = service.demo_data(real_demo)
    laptop = _laptop(data.layout)
    np.testing.assert_allclose(laptop["pos"], [0.60, 0.05, 0.0])
    assert laptop["yaw"] == pytest.approx(np.radians(8.0))
    assert data.layout["params"] == nominal["params"]  # the lid angle stays the task's
    # the preview's initial object state: the laptop base position (object_state[7:10]) moved
    state = service._initial_scene_state(service._derive(real_demo, info.edits))[0]
    np.testing.assert_allclose(state[7:10], [0.60, 0.05, 0.0], atol=1e-6)
    assert not np.allclose(state[7:10], before_state[7:10])
    # a rollout runs in that scene, and its MCAP world shows the laptop there
    job, rollout_id = service.start_rollout(RolloutRequest(demo_id=real_demo, method="kinematic", noise_level=0.0))
    assert service.wait_job(job.id, 120).state == "succeeded"
    log = read_rollout_log(service.rollout_mcap_path(rollout_id))
    first = log.object_poses["laptop"][0]
    np.testing.assert_allclose(first[:3, 3], [0.60, 0.05, 0.0], atol=1e-6)
    assert np.degrees(np.arctan2(first[1, 0], first[0, 0])) == pytest.approx(8.0, abs=1e-6)
    assert json.loads(dict(log.rollout.extra)["layout"]) == data.layout  # the log says which scene it ran in
    # so an export replays it there (its demo's recorded layout is the nominal one)
    from app.cli import main

    folder = service.storage.folder("rollouts", rollout_id)
    assert main(["export", "lerobot", "--data", str(folder), "--out", str(tmp_path / "lerobot")]) == 0
    # back to the demo's own layout
    service.edit_demo(real_demo, DemoEditsPatch(scene={}))
    assert service.demo_data(real_demo).layout == nominal


def test_a_patch_without_scene_keeps_the_placement(service, real_demo) -> None:
    service.edit_demo(real_demo, DemoEditsPatch(scene=PLACED))
    info = service.edit_demo(real_demo, DemoEditsPatch(trim_start=3))
    assert info.edits.trim_start == 3 and info.edits.scene["laptop"].xyz == (0.60, 0.05, 0.0)


@pytest.mark.parametrize("scene, expected", [
    ({"bowl": {"xyz": [0.5, 0.0, 0.0]}}, "not objects of task 'close_laptop'"),
    ({"laptop": {"xyz": [1.5, 0.0, 0.0]}}, "laptop x = 1.500 m is outside the robot's workspace"),
    ({"laptop": {"xyz": [0.5, -0.9, 0.0]}}, "laptop y = -0.900 m"),
    ({"laptop": {"xyz": [0.5, 0.0, -0.2]}}, "laptop z = -0.200 m"),
    ({"laptop": {"xyz": [0.5, 0.0]}}, "scene.laptop.xyz"),
    ({"laptop": {"xyz": [0.5, "nan", 0.0]}}, "finite"),
    ({"laptop": {"xyz": [0.5, 0.0, 0.0], "yaw_deg": "inf"}}, "yaw_deg"),
    ({"laptop": {"xyz": [0.5, 0.0, 0.0], "yaw": 3}}, "scene.laptop.yaw"),
])
def test_a_bad_placement_is_refused_naming_what_is_wrong_and_nothing_changes(client, service, real_demo,
                                                                            scene, expected) -> None:
    before = snapshot(service.storage.data_dir)
    response = client.patch(f"/api/demos/{real_demo}", json={"scene": scene})
    assert response.status_code == 422, response.text
    assert expected in response.json()["detail"], response.json()
    assert snapshot(service.storage.data_dir) == before


def test_fit_scene_route_suggests_the_laptop_placement_and_patch_stores_it(client, service, real_demo) -> None:
    response = client.post(f"/api/demos/{real_demo}/fit-scene")
    assert response.status_code == 200, response.text
    fit = response.json()
    laptop = fit["placement"]["laptop"]
    # the real hand closed a laptop far behind the nominal one (hinge at x = 0.62 m)
    assert 0.62 < laptop["xyz"][0] < 0.75 and laptop["xyz"][2] == 0.0
    assert 0 < fit["rms_mm"] < 30 and len(fit["frames_used"]) > 50
    assert fit["nominal"]["laptop"]["xyz"] == [0.52, 0.0, 0.0]
    assert service.get_demo(real_demo).edits.scene == {}  # a suggestion is not stored
    stored = client.patch(f"/api/demos/{real_demo}", json={"scene": fit["placement"]})
    assert stored.status_code == 200
    assert stored.json()["edits"]["scene"]["laptop"]["xyz"] == laptop["xyz"]


def test_fit_scene_is_refused_for_a_task_without_a_fit(client, service) -> None:
    job = service.create_simulated_demo("pick_bear", 0)
    demo_id = service.wait_job(job.id, 120).result["demo_id"]
    response = client.post(f"/api/demos/{demo_id}/fit-scene")
    assert response.status_code == 422
    body = response.json()
    assert body["error"] == "no_scene_fit" and "no placement fit for task 'pick_bear'" in body["detail"]
    assert client.post("/api/demos/demo-000000000000/fit-scene").status_code == 404


def test_the_bundled_real_demo_is_seeded_with_its_fitted_scene(make_service, monkeypatch) -> None:
    from demodiffusion_core.sim import tasks

    # the release demo and one synthetic demo: the other seven are not the point
    monkeypatch.setattr(tasks, "TASK_CLASSES", {"close_laptop": tasks.CloseLaptop})
    service = make_service(seed_examples=True)
    with TestClient(create_app(service, token=None)):
        job = next(j for j in service.list_jobs() if j.kind == "seed-examples")
        assert service.wait_job(job.id, 120).state == "succeeded"
    (demo,) = [d for d in service.list_demos() if d.source == "release-npy"]
    assert demo.edits.scene == service.fit_scene(demo.id).placement
    assert DemoEdits.model_validate(demo.edits.model_dump()).scene["laptop"].xyz[0] > 0.62
