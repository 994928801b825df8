"""The Demo panel's Scene folder (`app.studio.panels.scene_placement`), driven in-process:
the fit moves the laptop (and its lid) in the 3D view and is stored only on Save, a gizmo
drag moves it and is stored on Save, the Refine panel's edits keep it, Reset goes back
to the nominal layout."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import viser

from app.studio import launch_viewer
from tests.app.studio_support import studio_service


@pytest.fixture(scope="module")
def studio(tmp_path_factory, real_demo_path):
    service, demo_id = studio_service(tmp_path_factory.mktemp("scene-panel"), real_demo_path)
    viewer = launch_viewer(service, port=0)
    viewer.pick_demo(demo_id)
    assert viewer.wait_idle(60)
    yield viewer, service, demo_id
    viewer.close()
    service.close()


def _event() -> viser.GuiEvent:
    return viser.GuiEvent(client=None, client_id=None, target=None)


def test_fit_drag_save_and_reset_the_laptop(studio) -> None:
    viewer, service, demo_id = studio
    panel, scene = viewer.demo.scene, viewer.scene
    assert panel.placements == {"laptop": {"xyz": [0.52, 0.0, 0.0], "yaw_deg": 0.0}}
    assert panel.gizmo.visible and np.allclose(panel.gizmo.position, (0.52, 0.0, 0.0))
    lid_before = scene.object_poses_shown["laptop_lid"].copy()

    panel._fit(_event())
    fitted = service.fit_scene(demo_id).placement["laptop"]
    np.testing.assert_allclose(panel.placements["laptop"]["xyz"], fitted.xyz)
    np.testing.assert_allclose(scene.object_poses_shown["laptop"][:3, 3], fitted.xyz, atol=1e-9)
    shift = np.asarray(fitted.xyz) - (0.52, 0.0, 0.0)
    yaw = np.radians(fitted.yaw_deg)
    lid_now = scene.object_poses_shown["laptop_lid"]
    # the lid is carried: turned by the yaw about the laptop's reference point, then shifted
    c, s = np.cos(yaw), np.sin(yaw)
    expected = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ (lid_before[:3, 3] - (0.52, 0, 0)) + fitted.xyz
    np.testing.assert_allclose(lid_now[:3, 3], expected, atol=1e-9)
    assert np.linalg.norm(shift) > 0.1
    assert "RMS" in panel.info.content and "not saved" in panel.info.content
    assert service.get_demo(demo_id).edits.scene == {}  # a fit is a suggestion until saved

    # a drag of the gizmo (as viser reports it): 3 cm towards the robot, turned to 10 deg
    panel.gizmo.position = (fitted.xyz[0] - 0.03, fitted.xyz[1], 0.0)
    panel.gizmo.wxyz = (np.cos(np.radians(5.0)), 0.0, 0.0, np.sin(np.radians(5.0)))
    panel._dragged(SimpleNamespace(target=panel.gizmo))
    np.testing.assert_allclose(scene.object_poses_shown["laptop"][:3, 3], (fitted.xyz[0] - 0.03, fitted.xyz[1], 0.0))
    panel._save(_event())
    stored = service.get_demo(demo_id).edits.scene["laptop"]
    assert stored.xyz == pytest.approx((fitted.xyz[0] - 0.03, fitted.xyz[1], 0.0))
    assert stored.yaw_deg == pytest.approx(10.0)
    assert viewer.wait_idle(60)
    np.testing.assert_allclose(scene.object_poses_shown["laptop"][:3, 3], stored.xyz, atol=1e-9)  # redrawn there

    # the Refine panel's edits keep the placement
    viewer.refine.trim_start.value = 2
    viewer.refine._apply_edits(_event())
    edits = service.get_demo(demo_id).edits
    assert edits.trim_start == 2 and edits.scene["laptop"] == stored

    panel._reset(_event())
    assert service.get_demo(demo_id).edits.scene == {}
    np.testing.assert_allclose(scene.object_poses_shown["laptop"][:3, 3], (0.52, 0.0, 0.0), atol=1e-9)
    assert not viewer.errors, viewer.errors
