"""The Scene folder in a real browser (headless Chromium, slow): a fitted scene's
replay shows the laptop lid moving, and dragging the placement gizmo changes the
stored scene edit.

1. The synthetic human's close_laptop demo: *Fit scene to hand path*, *Save
   placement* (the stored edit is the fit), *Execute* kinematic, *Replay*; dragging
   the timeline's Frame slider to the end turns the lid's scene node from open to shut
   (the rollout's /tf says so, and the scene draws it).
2. The real closelaptop demo: fitted and saved the same way, its kinematic replay
   draws the laptop where the fit put it (its lid stays open: retargeted with the
   paper's zero tool offset the robot's TCP follows the wrist and never reaches a
   laptop placed where the hand met it; README "The real demo's scene").
3. Dragging the gizmo's y arrow with the mouse moves the laptop; *Save placement*
   stores the dragged placement.
"""
from __future__ import annotations

import numpy as np
import pytest

from tests.app.test_browser import (
    ARTIFACTS,
    CHROMEDRIVER,
    CHROMIUM,
    DISMISS_NOTIFICATIONS_JS,
    choose,
    move_slider_to,
    open_studio,
    start_chromium,
    wait_for,
)
from tests.app.test_browser_teleop import _projector, click

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scene_studio(tmp_path_factory, real_demo_path):
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.skip(f"needs Debian's chromium and chromium-driver ({CHROMIUM}, {CHROMEDRIVER})")
    from app.studio import launch_viewer
    from tests.app.studio_support import studio_service

    root = tmp_path_factory.mktemp("browser-scene")
    service, real_id = studio_service(root, real_demo_path)
    job = service.create_simulated_demo("close_laptop", 0)
    synthetic_id = service.wait_job(job.id, 120).result["demo_id"]
    viewer = launch_viewer(service, port=0)
    wait_for(lambda: viewer.ctx.selection.demo_id, 60, "the viewer to open a demo")
    assert viewer.wait_idle(60)
    driver = start_chromium(root / "chromium-profile")
    driver.set_script_timeout(180)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        open_studio(driver, viewer)
        driver.execute_script(DISMISS_NOTIFICATIONS_JS)
        yield driver, viewer, service, real_id, synthetic_id
    finally:
        driver.quit()
        viewer.close()
        service.close()


def _pick(driver, viewer, demo_id: str) -> None:
    choose(driver, viewer.demo.picker.handle, viewer.demo.picker.label_of(demo_id))
    wait_for(lambda: viewer.ctx.selection.demo_id == demo_id, 60, f"demo {demo_id} to be drawn")
    assert viewer.wait_idle(60)


def _fit_and_save(driver, viewer, service, demo_id: str):
    panel = viewer.demo.scene
    panel.last_fit = None
    click(driver, panel.fit)
    fit = wait_for(lambda: panel.last_fit, 60, "the fit")
    click(driver, panel.save)
    wait_for(lambda: service.get_demo(demo_id).edits.scene == fit.placement, 60, "the fitted placement to be stored")
    assert viewer.wait_idle(60)
    return fit


def _execute_kinematic_and_replay(driver, viewer, service, demo_id: str):
    if viewer.refine.method.value != "kinematic":
        choose(driver, viewer.refine.method, "kinematic")
        wait_for(lambda: viewer.refine.method.value == "kinematic", 30, "method kinematic")
    known = {r.id for r in service.list_rollouts()}
    click(driver, viewer.execute.button)
    new = wait_for(lambda: [r for r in service.list_rollouts() if r.id not in known], 30, "a rollout to start")[0]
    done = wait_for(lambda: (r := service.get_rollout(new.id)).state in ("succeeded", "failed") and r, 240,
                    "the rollout to finish")
    assert done.state == "succeeded" and done.demo_id == demo_id
    wait_for(lambda: viewer.rollouts.picker.selected_id == new.id
             or (viewer.rollouts.refresh() or viewer.rollouts.picker.select(new.id)), 30, "the rollout picked")
    click(driver, viewer.rollouts.replay)
    wait_for(lambda: viewer.ctx.selection.rollout_id == new.id and viewer.scene.track is not None
             and viewer.scene.track.objects, 60, "the replay on the timeline")
    return done


def _lid_angle_deg(pose: np.ndarray, laptop: np.ndarray) -> float:
    """The lid's hinge angle from its body pose in the laptop frame (0 shut; the lid body
    is built turned by the angle about the laptop's y axis)."""
    R = laptop[:3, :3].T @ pose[:3, :3]
    return float(np.degrees(np.arctan2(R[0, 2], R[0, 0])))


def test_a_fitted_scene_replay_shows_the_lid_closing(scene_studio) -> None:
    driver, viewer, service, _, synthetic_id = scene_studio
    _pick(driver, viewer, synthetic_id)
    fit = _fit_and_save(driver, viewer, service, synthetic_id)
    assert fit.rms_mm < 10
    done = _execute_kinematic_and_replay(driver, viewer, service, synthetic_id)
    scene = viewer.scene
    laptop = scene.object_poses_shown["laptop"].copy()
    np.testing.assert_allclose(laptop[:3, 3], fit.placement["laptop"].xyz, atol=1e-6)
    first = _lid_angle_deg(scene.object_poses_shown["laptop_lid"], laptop)
    move_slider_to(driver, viewer.timeline.time, viewer.timeline.time.max)
    wait_for(lambda: viewer.timeline.time.value >= viewer.timeline.time.max - 2, 30, "the timeline at its end")
    last = wait_for(lambda: (a := _lid_angle_deg(scene.object_poses_shown["laptop_lid"], laptop)) < first - 60 and a,
                    30, "the lid's scene node to turn shut")
    driver.save_screenshot(str(ARTIFACTS / "scene-1-lid-shut.png"))
    print(f"synthetic demo, fitted scene (RMS {fit.rms_mm:.1f} mm): lid {first:.0f} -> {last:.0f} deg, "
          f"success {done.success}")
    assert done.success and last < 10


def test_the_real_demo_replays_in_its_fitted_scene_and_the_gizmo_changes_the_placement(scene_studio) -> None:
    from selenium.webdriver.common.actions.action_builder import ActionBuilder

    driver, viewer, service, real_id, _ = scene_studio
    _pick(driver, viewer, real_id)
    fit = _fit_and_save(driver, viewer, service, real_id)
    done = _execute_kinematic_and_replay(driver, viewer, service, real_id)
    scene, placed = viewer.scene, fit.placement["laptop"]
    np.testing.assert_allclose(scene.object_poses_shown["laptop"][:3, 3], placed.xyz, atol=1e-6)
    print(f"real demo, fitted scene (RMS {fit.rms_mm:.1f} mm, laptop at {np.round(placed.xyz, 3)}): "
          f"kinematic success {done.success}")

    # drag the gizmo's y arrow (across the view) with the mouse, then save
    panel = viewer.demo.scene
    start = np.array(panel.gizmo.position)
    yaw = np.radians(placed.yaw_deg)
    axis = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    project = _projector(driver, viewer)
    grab = project(start + 0.18 * axis)
    toward = project(start + 0.30 * axis) - grab
    actions = ActionBuilder(driver, duration=50)  # absolute page coordinates: the pointer was on a button
    pointer = actions.pointer_action
    pointer.move_to_location(*np.round(grab).astype(int)).pointer_down()
    for i in range(1, 9):  # a slow drag, as a person's
        pointer.move_to_location(*np.round(grab + toward * i / 8).astype(int)).pause(0.1)
    pointer.pointer_up()
    actions.perform()
    wait_for(lambda: abs(panel.placements["laptop"]["xyz"][1] - start[1]) > 0.02, 30, "the laptop to follow the gizmo")
    driver.save_screenshot(str(ARTIFACTS / "scene-2-dragged.png"))
    moved = dict(panel.placements["laptop"])
    click(driver, panel.save)
    stored = wait_for(lambda: (s := service.get_demo(real_id).edits.scene["laptop"]).xyz != placed.xyz and s, 60,
                      "the dragged placement to be stored")
    assert stored.xyz[1] == pytest.approx(moved["xyz"][1], abs=0.01) and abs(stored.xyz[1] - placed.xyz[1]) > 0.02
    assert stored.xyz[2] == 0.0  # the gizmo moves it on the table only
    assert not viewer.errors, viewer.errors
