"""Recording a demo from connected cameras through the service: fake cameras (this machine
has none) drawing a hand seen by a parallel stereo pair; the "no cameras" path for real."""
from __future__ import annotations

import json

import numpy as np
import pytest

from demodiffusion_core.capture.live import CameraError
from demodiffusion_core.capture.rig import CameraRig
from server.service import ServiceConfig, StudioService
from tests.capture.stereo import DEPTH_M, stereo_hand_frames, stereo_rig
from tests.capture.test_live import FakeCamera
from tests.server.conftest import snapshot

def _fake_cameras(rig: CameraRig) -> list[FakeCamera]:
    images = stereo_hand_frames(8)
    return [FakeCamera(name, 15, size=(640, 480), device_clock=True, draw=lambda i, im=images[name]: im[i % len(im)])
            for name in rig.names]


def test_a_recording_from_cameras_becomes_a_demo(tmp_path, tiny_policy) -> None:
    opened: list[FakeCamera] = []

    def sources(rig: CameraRig) -> list[FakeCamera]:
        opened.extend(_fake_cameras(rig))
        return opened

    service = StudioService(ServiceConfig(data_dir=tmp_path / "data", seed_examples=False), policy=tiny_policy,
                            camera_sources=sources)
    service.start()
    try:
        rig_id = service.add_rig(json.dumps(stereo_rig().to_dict()).encode(), "stereo").id
        job = service.wait_job(service.record_demo_from_cameras(rig_id, 0.6, "close_laptop").id)
        assert job.state == "succeeded", job.error
        assert all(camera.closed for camera in opened)
        info = service.get_demo(job.result["demo_id"])
        assert info.source == "cameras" and job.result["views"] == ["c0", "c1"]
        folder = service.storage.folder("demos", info.id)
        assert (folder / "recording.mcap").is_file() and (folder / "rig.json").is_file()
        data = service.demo_data(info.id)
        depth = np.asarray(data.hand.keypoints)[..., 2][np.asarray(data.hand.valid)]
        assert np.median(depth) == pytest.approx(DEPTH_M, rel=0.03)
    finally:
        service.close()


def test_no_cameras_is_refused_at_once_and_nothing_is_stored(make_service, monkeypatch) -> None:
    import demodiffusion_core.capture.live as live

    monkeypatch.setattr(live, "list_cameras", lambda *a, **k: [])  # whatever this machine has
    service = make_service()
    rig_id = service.add_rig(json.dumps(stereo_rig().to_dict()).encode(), "stereo").id
    before = snapshot(service.storage.data_dir)
    with pytest.raises(CameraError, match="no cameras found"):
        service.record_demo_from_cameras(rig_id, 1.0, "close_laptop")
    assert snapshot(service.storage.data_dir) == before
    with pytest.raises(Exception, match="seconds"):
        service.record_demo_from_cameras(rig_id, 500.0, "close_laptop")


def test_the_record_route_says_when_no_cameras_are_connected(client, service, monkeypatch) -> None:
    import demodiffusion_core.capture.live as live

    monkeypatch.setattr(live, "list_cameras", lambda *a, **k: [])
    rig_id = service.add_rig(json.dumps(stereo_rig().to_dict()).encode(), "stereo").id
    r = client.post("/api/demos/record", json={"rig_id": rig_id, "seconds": 2, "task": "close_laptop"})
    assert r.status_code == 422 and "no cameras found" in r.json()["detail"]
    r = client.post("/api/demos/record", json={"rig_id": rig_id, "seconds": 0, "task": "close_laptop"})
    assert r.status_code == 422
    assert client.get("/api/health").json()["status"] == "ok"
