"""The studio follows the store without a refresh button: demos and rollouts made or
deleted through the service (as the REST API does) reach the panels, and a selected demo
that disappears is deselected with a notice."""
from __future__ import annotations

import time

import pytest

from app.studio import launch_viewer
from tests.app.studio_support import studio_service


def wait_for(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


@pytest.fixture(scope="module")
def synced(tmp_path_factory, real_demo_path):
    service, demo_id = studio_service(tmp_path_factory.mktemp("sync"), real_demo_path)
    viewer = launch_viewer(service, port=0, poll_s=0.2)
    wait_for(lambda: viewer.ctx.selection.demo_id is not None, 30, "the first demo to open")
    assert viewer.wait_idle(60)
    yield viewer, service, demo_id
    viewer.close()
    service.close()


def test_a_demo_added_elsewhere_appears(synced, real_demo_path) -> None:
    viewer, service, _ = synced
    info = service.import_demo(real_demo_path.read_bytes(), "other.npy", "close_laptop", name="added through the API")
    wait_for(lambda: info.id in viewer.demo.picker.ids, 30, "the new demo in the Demo dropdown")
    assert viewer.ctx.selection.demo_id != info.id  # listed, not forced on the user


def test_the_selected_demo_deleted_elsewhere_is_deselected(synced, real_demo_path) -> None:
    viewer, service, _ = synced
    info = service.import_demo(real_demo_path.read_bytes(), "doomed.npy", "close_laptop", name="doomed")
    viewer.pick_demo(info.id)
    assert viewer.wait_idle(60)
    assert viewer.scene.track is not None
    position, look_at = viewer.scene.framed  # the camera frames the demo's path
    path = viewer.ctx.selection.demo.robot_demo.retargeted.tcp_poses[:, :3, 3]
    import numpy as np

    assert np.all(np.asarray(look_at) > path.min(axis=0) - 0.1) and np.all(np.asarray(look_at) < path.max(axis=0) + 0.1)
    assert np.linalg.norm(np.subtract(position, look_at)) < 1.5
    service.delete_demo(info.id)
    wait_for(lambda: viewer.watcher.deselected[-1:] == [info.id] and "No demo selected" in viewer.demo.info.content,
             10, "the deleted demo to be deselected")
    assert viewer.watcher.deselected[-1] == info.id
    assert viewer.demo.picker.selected_id is None and info.id not in viewer.demo.picker.ids
    assert viewer.demo.picker.handle.value == "(pick a demo)"
    assert "No demo selected" in viewer.demo.info.content and info.id in viewer.demo.info.content
    assert viewer.scene.track is None and viewer.timeline.play.disabled
    assert not viewer.errors, viewer.errors


def test_a_rollout_started_elsewhere_appears_with_its_state(synced) -> None:
    from server.schemas import RolloutRequest

    viewer, service, demo_id = synced
    job, rollout_id = service.start_rollout(RolloutRequest(demo_id=demo_id, method="kinematic"))
    assert service.wait_job(job.id, timeout=180).state == "succeeded"
    wait_for(lambda: rollout_id in viewer.rollouts.picker.ids, 30, "the rollout in the Rollouts dropdown")
    wait_for(lambda: (viewer.rollouts.picker.label_of(rollout_id) or "").split(" · ")[-1].startswith(("✅", "❌")),
             10, "its outcome in the label")


def test_a_replay_moves_the_lid(synced) -> None:
    """The replay poses the task's bodies from the log: the lid is where the log says at
    every frame, and it moves from the first frame to the last."""
    import numpy as np

    from demodiffusion_core.logs.rollout_log import read_rollout_log
    from server.schemas import RolloutRequest

    viewer, service, _ = synced
    demo_id = service.wait_job(service.create_simulated_demo("close_laptop", 0).id, timeout=240).result["demo_id"]
    job, rollout_id = service.start_rollout(RolloutRequest(demo_id=demo_id, method="kinematic"))
    assert service.wait_job(job.id, timeout=300).state == "succeeded"
    track = viewer.rollouts.replay_rollout(rollout_id)
    lid = read_rollout_log(service.rollout_mcap_path(rollout_id)).object_poses["laptop_lid"]
    viewer.scene.set_frame(0)
    np.testing.assert_allclose(viewer.scene.object_poses_shown["laptop_lid"], lid[0], atol=1e-9)
    viewer.scene.set_frame(track.num_frames - 1)
    np.testing.assert_allclose(viewer.scene.object_poses_shown["laptop_lid"], lid[-1], atol=1e-9)
    assert viewer.scene.drawn_executed and rollout_id in viewer.refine.drawn.content  # says what is drawn
    turned = np.degrees(np.arccos(np.clip((np.trace(lid[0][:3, :3].T @ lid[-1][:3, :3]) - 1) / 2, -1, 1)))
    assert turned > 60  # the lid turned about its hinge: it came down
