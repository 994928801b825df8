"""The studio viewer, server side (no browser): a real viser server over a real
StudioService on a temp folder, with the authors' closelaptop demo.

References: our own retargeting of the release file for the drawn paths, pinocchio FK
for the robot viser poses (yourdfpy's FK of the same URDF), the simulation's camera
poses for the frustums, the service's own preview for the refined path, and the mcap
library's reader for the replayed log.
"""
from __future__ import annotations

import json
import time
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader

from app.studio import launch_viewer
from app.studio.scene import segments
from app.studio.worker import LatestWins
from demodiffusion_core.demo import retarget_to_robot
from demodiffusion_core.hand.io import load_release_npy
from demodiffusion_core.robot.model import PandaModel
from demodiffusion_core.sim.scene import CAPTURE_CAMERAS
from demodiffusion_core.types import RetargetParams
from server.schemas import RolloutRequest
from tests.app.studio_support import studio_service


@pytest.fixture(scope="module")
def studio(tmp_path_factory, real_demo_path):
    service, demo_id = studio_service(tmp_path_factory.mktemp("studio"), real_demo_path)
    viewer = launch_viewer(service, port=0)
    deadline = time.monotonic() + 30
    while viewer.ctx.selection.demo_id is None and time.monotonic() < deadline:  # opens the demo by itself
        time.sleep(0.05)
    assert viewer.wait_idle(60)
    yield viewer, service, demo_id
    viewer.close()
    service.close()


def _refined_preview_segments(service, demo_id: str, k: float, seed: int = 0) -> np.ndarray:
    preview = service.preview(demo_id, method="demodiffusion", noise_level=k, seed=seed)
    return segments(np.asarray(preview.refined_tcp))


def test_opens_the_real_demo_in_its_scene(studio, real_demo_path) -> None:
    viewer, _, demo_id = studio
    assert viewer.ctx.selection.demo_id == demo_id  # the release demo is opened first
    scene = viewer.scene
    hand, _ = load_release_npy(real_demo_path)
    reference = retarget_to_robot(hand).retargeted
    # the retargeted path, dotted: one point per frame, where our own retargeting puts it
    drawn = np.asarray(scene._retargeted.points)
    np.testing.assert_allclose(drawn, reference.tcp_poses[:, :3, 3], atol=1e-5)
    closed = np.asarray(scene._retargeted_closed.points) if scene._retargeted_closed.visible else np.zeros((0, 3))
    assert len(closed) == int((reference.gripper_closing >= 0.5).sum())
    # the task scene: table, laptop base and lid (+ the keyboard inset)
    assert scene.task_primitives >= 3
    # the capture rig: the simulation's four cameras, at their poses
    assert [c.name for c in scene.shown_rig.cameras] == list(CAPTURE_CAMERAS)
    assert viewer.timeline.time.max == reference.num_frames - 1


def test_robot_follows_the_timeline(studio) -> None:
    viewer, _, _ = studio
    track = viewer.scene.track
    fk = PandaModel()
    for i in (0, 75, 180):
        viewer.timeline.time.value = i
        # viser's URDF (yourdfpy) pose of the TCP frame vs pinocchio's FK of the same joints
        urdf = viewer.scene.robot._urdf
        np.testing.assert_allclose(urdf.get_transform("panda_hand_tcp", "panda_link0"), fk.fk(track.q[i]), atol=1e-6)
        np.testing.assert_allclose(viewer.scene._tcp.position, track.tcp[i], atol=1e-9)
        kp = track.hand[i]
        np.testing.assert_allclose(np.asarray(viewer.scene._hand_points.points), kp[np.isfinite(kp).all(1)], atol=1e-6)


def test_slider_redraws_the_refined_path(studio) -> None:
    viewer, service, demo_id = studio
    viewer.set_noise_level(0.0)
    assert viewer.wait_idle(30)
    at_zero = viewer.scene.refined_points.copy()
    # k = 0 is kinematic retargeting: the refined path is the retargeted one
    preview0 = service.preview(demo_id, method="demodiffusion", noise_level=0.0, seed=0)
    np.testing.assert_allclose(at_zero, segments(np.asarray(preview0.retargeted_tcp)), atol=1e-6)
    count = viewer.stats.total.summary()["count"]
    viewer.set_noise_level(0.7)
    assert viewer.wait_idle(30)
    moved = viewer.scene.refined_points
    assert np.abs(moved - at_zero).max() > 1e-3  # the path changed
    np.testing.assert_allclose(moved, _refined_preview_segments(service, demo_id, 0.7), atol=1e-6)
    assert viewer.stats.total.summary()["count"] == count + 1
    assert viewer.refine.status.content.startswith("k = s*/S = **0.70**")


def test_a_burst_of_slider_moves_draws_the_last_value(studio) -> None:
    viewer, service, demo_id = studio
    viewer.stats.clear()
    values = np.round(np.linspace(0.2, 0.6, 12), 2)
    for k in values:
        viewer.set_noise_level(float(k))
    assert viewer.wait_idle(30)
    np.testing.assert_allclose(viewer.scene.refined_points, _refined_preview_segments(service, demo_id, values[-1]),
                               atol=1e-6)
    stats = viewer.stats.summary()
    assert stats["dropped"] > 0  # stale requests were not computed
    assert stats["total"]["count"] + stats["dropped"] == len(values)


def test_backend_errors_become_notifications_and_the_ui_recovers(studio, monkeypatch) -> None:
    viewer, service, demo_id = studio
    errors_before = len(viewer.errors)

    def broken(*args, **kwargs):
        raise RuntimeError("preview backend down")

    monkeypatch.setattr(service, "preview", broken)
    viewer.set_noise_level(0.33)
    assert viewer.wait_idle(30)
    assert viewer.errors[errors_before:] == ["Preview: RuntimeError: preview backend down"]
    monkeypatch.undo()
    viewer.set_noise_level(0.34)
    assert viewer.wait_idle(30)
    np.testing.assert_allclose(viewer.scene.refined_points, _refined_preview_segments(service, demo_id, 0.34), atol=1e-6)
    # a guarded GUI callback: a bad request is reported, never raised into viser
    guarded = viewer.ctx.guard("Delete demo", lambda event: service.delete_demo("demo-000000000000"))
    guarded(type("Event", (), {"client": None})())
    assert viewer.errors[-1] == "Delete demo: demo 'demo-000000000000' does not exist"  # for a person: no class name
    assert service.get_demo(demo_id).id == demo_id  # nothing stored was touched


def test_replay_of_a_rollout_follows_its_log(studio) -> None:
    viewer, service, demo_id = studio
    job, rollout_id = service.start_rollout(RolloutRequest(demo_id=demo_id, method="kinematic", seed=0))
    assert service.wait_job(job.id, timeout=120).state == "succeeded"
    viewer.rollouts.refresh()
    assert viewer.rollouts.picker.selected_id is not None
    track = viewer.rollouts.replay_rollout(rollout_id)
    with open(service.rollout_mcap_path(rollout_id), "rb") as f:
        joints = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/joint_states"])]
    np.testing.assert_allclose(track.q, [j["q"] for j in joints], atol=1e-12)
    np.testing.assert_allclose(viewer.scene.refined_points[:, 0], np.array([j["tcp_position"] for j in joints])[:-1],
                               atol=1e-5)
    assert viewer.timeline.source.content.startswith(f"**rollout {rollout_id}**")
    viewer.timeline.time.value = track.num_frames - 1
    np.testing.assert_allclose(viewer.scene._tcp.position, track.tcp[-1], atol=1e-9)


def test_latest_wins_runs_each_request_or_drops_it() -> None:
    seen, errors = [], []

    def handle(item):
        time.sleep(0.02)
        if item.request == "bad":
            raise ValueError("bad request")
        seen.append(item.request)

    worker = LatestWins(handle, lambda item, exc: errors.append(str(exc)), debounce_s=0.05)
    try:
        worker.submit("bad")
        assert worker.wait_idle(5)
        for i in range(20):
            worker.submit(i)
        assert worker.wait_idle(5)
    finally:
        worker.close()
    assert errors == ["bad request"]  # the worker survived the error
    assert seen[-1] == 19 and len(seen) < 20 and seen == sorted(seen)


def test_play_advances_the_timeline_and_pauses(studio) -> None:
    viewer, _, demo_id = studio
    viewer.pick_demo(demo_id)
    timeline = viewer.timeline
    timeline.speed.value = "4x"
    timeline._toggle(None)
    deadline = time.monotonic() + 10
    while timeline.time.value < 10 and time.monotonic() < deadline:
        time.sleep(0.05)
    timeline._toggle(None)  # pause
    stopped = timeline.time.value
    time.sleep(0.3)
    assert 10 <= stopped == timeline.time.value < viewer.scene.track.num_frames - 1
    np.testing.assert_allclose(viewer.scene._tcp.position, viewer.scene.track.tcp[stopped], atol=1e-9)


def test_edits_and_delete_from_the_panels(studio, real_demo_path) -> None:
    viewer, service, demo_id = studio
    other = service.import_demo(real_demo_path.read_bytes(), "copy.npy", "close_laptop", name="copy")
    viewer.pick_demo(other.id)
    refine = viewer.refine
    refine.trim_start.value, refine.trim_end.value = 10, 20
    refine.nudge.value = (0.0, 0.0, 0.02)
    assert refine.tool_offset.value == (0.0, 0.0, 0.0)  # an import's own: the wrist on the TCP
    refine.tool_offset.value = (0.0, 0.0, 0.1)
    refine._apply_edits(SimpleNamespace(client=None))
    assert viewer.scene.track.num_frames == 282 - 30
    assert service.get_demo(other.id).edits.trim_start == 10
    assert service.get_demo(other.id).tool_offset == (0.0, 0.0, 0.1)
    reference = retarget_to_robot(service.demo_data(other.id).hand, RetargetParams(tool_offset=(0.0, 0.0, 0.1))).retargeted
    np.testing.assert_allclose(viewer.scene.track.tcp, reference.tcp_poses[:, :3, 3], atol=1e-9)
    viewer.demo._delete(SimpleNamespace(client=None))
    assert other.id not in {d.id for d in service.list_demos()}
    assert viewer.ctx.selection.demo_id == viewer.demo.picker.selected_id != other.id  # moved on to another demo
    assert service.get_demo(demo_id).edits.trim_start == 0  # the other demo is untouched


def _zip(files: dict[str, bytes]) -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def test_upload_archives_are_read_or_rejected_clearly() -> None:
    from app.studio.panels.calibration import board_images_from_zip
    from app.studio.panels.demo import videos_from_zip
    from demodiffusion_core.errors import ValidationError

    assert videos_from_zip(_zip({"cam0.mp4": b"a", "sub/cam1.MP4": b"b", "notes.txt": b"x"})) == {"cam0": b"a", "cam1": b"b"}
    with pytest.raises(ValidationError, match="not a .zip"):
        videos_from_zip(b"not a zip")
    with pytest.raises(ValidationError, match="no video files"):
        videos_from_zip(_zip({"readme.txt": b"x"}))
    with pytest.raises(ValidationError, match="appears twice"):
        videos_from_zip(_zip({"a/cam0.mp4": b"a", "b/cam0.mp4": b"b"}))
    images = board_images_from_zip(_zip({"cam1/02.png": b"2", "cam1/01.png": b"1", "cam0/a.jpg": b"a"}))
    assert images == {"cam1": [b"1", b"2"], "cam0": [b"a"]}
    with pytest.raises(ValidationError, match="not in a camera folder"):
        board_images_from_zip(_zip({"loose.png": b"x"}))


def test_recording_from_cameras_without_cameras_says_so(studio, monkeypatch) -> None:
    import demodiffusion_core.capture.live as live
    from demodiffusion_core.sim.capture_demo import simulated_capture_rig

    viewer, service, demo_id = studio
    monkeypatch.setattr(live, "list_cameras", lambda *a, **k: [])
    event = type("Event", (), {"client": None})()
    click = viewer.ctx.guard("Record from cameras", viewer.demo._record_from_cameras)
    assert not service.list_rigs()
    click(event)
    assert viewer.errors[-1].startswith("Record from cameras: no rig stored")
    service.add_rig(json.dumps(simulated_capture_rig().to_dict()).encode(), "sim rig")
    viewer.demo.refresh_rigs()
    click(event)
    assert "no cameras found" in viewer.errors[-1]
    assert not viewer.demo.record_cameras.disabled  # the UI stays usable


def test_prior_cloud_marks_its_gripper_closed_frames(studio) -> None:
    """The prior cloud has the gripper-closed style of the other paths (issue 13): its
    closed frames (closing >= 0.5) are drawn again, larger and darker; the legend says so."""
    from app.studio.scene import PRIOR_CLOSED_RGB, legend_html

    viewer, service, demo_id = studio
    a = np.column_stack([np.linspace(0.3, 0.5, 6), np.zeros(6), np.full(6, 0.2)])
    b = a + [0.0, 0.1, 0.0]
    closing_a, closing_b = np.array([0, 0, 0.6, 1, 1, 0.2]), np.zeros(6)
    viewer.scene.show_refined(a, np.zeros(6), [a, b], [closing_a, closing_b])
    np.testing.assert_allclose(viewer.scene._prior_closed.points, a[2:5], atol=1e-6)
    assert viewer.scene._prior_closed.visible and len(viewer.scene._prior.points) == 12
    viewer.scene.show_refined(a, np.zeros(6), [a, b], [closing_b, closing_b])
    assert not viewer.scene._prior_closed.visible  # nothing closed: nothing marked
    assert "prior cloud, gripper closed" in legend_html() and f"rgb{PRIOR_CLOSED_RGB}" in legend_html()
    # the service sends each sample's gripper with its path
    preview = service.preview(demo_id, method="demodiffusion", noise_level=0.2, seed=0)
    assert len(preview.policy_samples_gripper) == len(preview.policy_samples)
    for path, closing in zip(preview.policy_samples, preview.policy_samples_gripper):
        assert len(closing) == len(path)
