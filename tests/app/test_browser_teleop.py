"""Teleop in a real browser (Debian's headless Chromium, Selenium), on the simulated Panda.

1. Start a gizmo session with the page's *Start* button, grab the TCP gizmo's x arrow
   with the mouse and drag it (the clutch is held while dragging): the gizmo moves in
   the page and on the server, and the simulated TCP (pinocchio FK of the measured
   joints) follows it to within `TRACKING_TOLERANCE_M` while the mouse is held.
2. With the robot moving (targets streamed as a REST client would), press the page's
   **E-STOP**: the safety layer sends zero velocity at the loop's next step and the
   loop takes no further step (the e-stop acts within one control period); the session
   ends "estopped" with its episode kept.
3. Hand mode: start a hand session from the panel (the simulated capture rig watching
   the synthetic operator, the live path pipelined as the studio runs it), tick the
   page's *Clutch*: the simulated TCP tracks the operator's retargeted wrist (computed
   independently from the operator's true keypoints at each command's send time) within
   `HAND_TRACKING_MEDIAN_M` / `HAND_TRACKING_P95_M`, the operator closes the laptop
   through the robot, and the live hand skeleton is drawn in the scene (on the true
   hand, redrawn as new captures come) and removed when the session stops.
The deterministic version of 3 (a fake clock, no browser) is tests/teleop/test_hand.py.
Screenshots go to tests/artifacts/browser/.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from demodiffusion_core.robot.model import PandaModel
from tests.app.test_browser import ARTIFACTS, CHROMEDRIVER, CHROMIUM, element, start_chromium, wait_for

pytestmark = pytest.mark.slow

#: Measured: 1.1 mm between the dragged gizmo (moved 119 mm) and the TCP once it caught up.
TRACKING_TOLERANCE_M = 0.005
#: Hand mode in real time with the page open: the TCP against the operator's retargeted
#: wrist at each command's send time. Measured in three runs (load average 1.4-6): median
#: 5.1-5.3 mm, p95 14.1-14.8 mm, max 24-32 mm over the 14 s task (213-223 steps, engaged
#: but for up to 3 ramping).
HAND_TRACKING_MEDIAN_M = 0.015
HAND_TRACKING_P95_M = 0.035
#: The drawn skeleton against the operator's true keypoints at its capture time.
HAND_DRAWN_MEDIAN_M = 0.02


@pytest.fixture(scope="module")
def teleop_studio(tmp_path_factory):
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.skip(f"needs Debian's chromium and chromium-driver ({CHROMIUM}, {CHROMEDRIVER})")
    from app.studio import launch_viewer
    from server.service import ServiceConfig, StudioService

    root = tmp_path_factory.mktemp("browser-teleop")
    service = StudioService(ServiceConfig(data_dir=root / "recordings", seed_examples=False))
    service.start()
    service.teleop.idle_stop_s = 3600.0  # a slow page must not look like an operator who left
    viewer = launch_viewer(service, port=0)
    driver = start_chromium(root / "chromium-profile", window="--window-size=1000,700")
    driver.set_script_timeout(180)  # software WebGL on a loaded machine: every command waits for the page
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        driver.get(viewer.url)
        wait_for(lambda: viewer.server.get_clients(), 60, "the page to connect to viser")
        wait_for(lambda: driver.find_elements("id", viewer.teleop.start._impl.uuid), 60, "the teleop Start button")
        yield driver, viewer, service
    finally:
        driver.quit()
        viewer.close()
        service.close()


def _shot(driver, name: str) -> None:
    """A screenshot for the artifacts; a renderer too busy to answer skips it (not the test's point)."""
    from selenium.common.exceptions import TimeoutException

    try:
        driver.save_screenshot(str(ARTIFACTS / name))
    except TimeoutException:
        pass


def click(driver, handle) -> None:
    el = element(driver, handle)
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", el)
    el.click()


def _projector(driver, viewer):
    """World point (3,) -> page pixel (x, y), from the browser's own camera (OpenCV
    axes, vertical field of view) and the canvas' place in the page."""
    import viser.transforms as tf
    from selenium.webdriver.common.by import By

    cam = next(iter(viewer.server.get_clients().values())).camera
    R = tf.SO3(np.asarray(cam.wxyz)).as_matrix()
    t = np.asarray(cam.position)
    canvas = max(driver.find_elements(By.TAG_NAME, "canvas"), key=lambda c: c.size["width"] * c.size["height"])
    left, top, width, height = driver.execute_script(
        "const r = arguments[0].getBoundingClientRect(); return [r.left, r.top, r.width, r.height];", canvas)
    f = (height / 2) / np.tan(cam.fov / 2)

    def project(p: np.ndarray) -> np.ndarray:
        pc = R.T @ (np.asarray(p, dtype=np.float64) - t)
        return np.array([left + width / 2 + f * pc[0] / pc[2], top + height / 2 + f * pc[1] / pc[2]])

    return project


def _start_session(driver, viewer, service, mode: str = "gizmo") -> str:
    from tests.app.test_browser import choose

    if viewer.teleop.mode.value != mode:
        choose(driver, viewer.teleop.mode, mode)
        wait_for(lambda: viewer.teleop.mode.value == mode, 30, f"mode {mode}")
    click(driver, viewer.teleop.start)
    sid = wait_for(lambda: viewer.teleop.session_id, 60, "the session to start")
    wait_for(lambda: service.teleop.get(sid).steps > 5, 30, "the loop to run")
    return sid


def _tcp(service, sid: str) -> np.ndarray:
    return PandaModel().fk(np.asarray(service.teleop.get(sid).q)[None])[0]


def test_drag_the_gizmo_and_the_tcp_follows(teleop_studio):
    from selenium.webdriver.common.action_chains import ActionChains

    from demodiffusion_core.robot.model import HOME_Q

    driver, viewer, service = teleop_studio
    project = _projector(driver, viewer)  # before the session: the page is busier once the robot moves
    start = PandaModel().fk(HOME_Q[None])[0, :3, 3]  # where the gizmo appears: the TCP at the ready pose
    axis = np.array([1.0, 0.0, 0.0])  # the TCP's x axis at the ready pose (the gizmo's own x arrow)
    grab = project(start + 0.13 * axis)
    toward = project(start + 0.23 * axis) - grab
    sid = _start_session(driver, viewer, service)
    np.testing.assert_allclose(viewer.teleop.gizmo.position, start, atol=1e-3)
    _shot(driver, "teleop-1-start.png")
    chain = ActionChains(driver, duration=50)
    chain.move_by_offset(*np.round(grab).astype(int)).click_and_hold()
    for _ in range(10):  # a slow drag, as a person's
        chain.move_by_offset(*np.round(toward / 10).astype(int)).pause(0.1)
    chain.perform()
    moved = wait_for(lambda: np.linalg.norm(np.array(viewer.teleop.gizmo.position) - start) > 0.02, 30,
                     "the gizmo to move with the mouse")
    assert moved and viewer.teleop._held.is_set()  # the drag holds the clutch
    target = np.array(viewer.teleop.gizmo.position)

    def settled() -> bool:  # the drag's last pointer events may still be on their way to the server
        before = np.array(viewer.teleop.gizmo.position)
        time.sleep(0.5)
        return bool(np.allclose(before, viewer.teleop.gizmo.position, atol=1e-4))

    def caught_up() -> tuple[float] | None:
        err = float(np.linalg.norm(_tcp(service, sid)[:3, 3] - np.array(viewer.teleop.gizmo.position)))
        return (err,) if err < TRACKING_TOLERANCE_M else None

    wait_for(settled, 30, "the dragged gizmo to settle")
    (err,) = wait_for(caught_up, 30, "the TCP to reach the dragged gizmo")
    _shot(driver, "teleop-2-dragged.png")
    ActionChains(driver).release().perform()
    wait_for(lambda: not viewer.teleop._held.is_set(), 30, "the clutch to be released with the mouse")
    assert service.teleop.get(sid).state in ("idle", "engaged")
    print(f"gizmo moved {np.linalg.norm(target - start) * 1000:.0f} mm; TCP within {err * 1000:.2f} mm of it")
    assert err < TRACKING_TOLERANCE_M
    service.teleop.stop(sid)


def test_estop_in_the_page_stops_the_moving_robot_within_one_period(teleop_studio):
    from demodiffusion_core.robot.safety import find_safety_layer
    from server.teleop import TeleopTarget

    driver, viewer, service = teleop_studio
    service.robots.release_estop("sim")
    sid = _start_session(driver, viewer, service)
    session = service.teleop._sessions[sid]
    start = np.asarray(service.teleop.get(sid).tcp_pose)
    stop_streaming = threading.Event()

    def stream() -> None:  # a REST client moving the target in a 5 cm circle
        t0 = time.monotonic()
        while not stop_streaming.is_set():
            target = start.copy()
            phase = 2 * np.pi * 0.5 * (time.monotonic() - t0)
            target[:3, 3] += 0.05 * np.array([np.cos(phase) - 1, np.sin(phase), 0.0])
            try:
                service.teleop.target(sid, TeleopTarget(tcp_pose=target.tolist(), gripper=0.0))
            except Exception:  # noqa: BLE001 - the session ended (e-stopped)
                return
            time.sleep(1 / 30)

    streamer = threading.Thread(target=stream, daemon=True)
    streamer.start()
    wait_for(lambda: service.teleop.get(sid).state == "engaged", 30, "the robot to follow the moving target")
    time.sleep(1.0)
    at_press: dict = {}
    estop = service.robots.estop

    def recording_estop(reason: str = "e-stop") -> dict:
        at_press.update(steps=session.loop.steps, dq=np.abs(session.loop.obs.robot.dq).max(), time=time.monotonic())
        return estop(reason)

    service.robots.estop = recording_estop
    try:
        click(driver, viewer.estop.button)
        info = wait_for(lambda: (lambda i: i if not i.active else None)(service.teleop.get(sid)), 30,
                        "the session to end by the e-stop")
    finally:
        service.robots.estop = estop
        stop_streaming.set()
    _shot(driver, "teleop-3-estop.png")
    assert at_press["dq"] > 0.05  # the arm was moving when the e-stop was pressed
    assert info.state == "estopped" and "e-stop" in info.message
    # the loop's next step is the safety layer's zero-velocity step, and the last
    assert session.loop.steps - at_press["steps"] <= 1
    report = find_safety_layer(session.env).last_report
    assert "estop" in report.limited and not report.sent[:7].any()
    assert service.episodes.get(info.episode_id).steps >= at_press["steps"] - 1  # the recording is kept
    service.robots.release_estop("sim")


def test_hand_mode_the_tcp_tracks_the_operators_wrist_and_the_hand_is_drawn(teleop_studio):
    from demodiffusion_core.teleop.hand import retarget_frame

    driver, viewer, service = teleop_studio
    service.robots.release_estop("sim")  # a test before may have left it latched
    sid = _start_session(driver, viewer, service, mode="hand")
    session = service.teleop._sessions[sid]
    cams = session.hand.source  # the simulated capture rig watching the synthetic operator
    operator, params, model = cams.operator, cams.operator.retarget_params(), PandaModel()
    scene = viewer.scene
    wait_for(lambda: scene.teleop_hand_shown is not None and len(scene.teleop_hand_shown) >= 15, 60,
             "the live hand skeleton in the scene")
    assert service.teleop.get(sid).state == "idle"  # the hand is seen, but without the clutch nothing moves
    steps: list = []
    on_step = session.loop.on_step
    session.loop.on_step = lambda step: (session.hand.clutch and steps.append(step), on_step(step))  # clutch held
    draws: list[tuple[float, np.ndarray]] = []
    show = scene.show_teleop_hand

    def recording_show(keypoints):  # noqa: ANN001, ANN202 - what the panel draws, with its capture time
        if keypoints is not None:
            draws.append((viewer.teleop._hand_time, np.asarray(keypoints)))
        return show(keypoints)

    scene.show_teleop_hand = recording_show
    try:
        click(driver, viewer.teleop.clutch)
        wait_for(lambda: viewer.teleop.clutch.value and session.hand.clutch, 30, "the page's clutch to be held")
        wait_for(lambda: service.teleop.get(sid).state == "engaged", 30, "the robot to follow the hand")
        _shot(driver, "teleop-4-hand.png")
        wait_for(lambda: cams.elapsed(service.teleop.clock()) > operator.duration_s + 1.0, 60,
                 "the operator to finish the task")
    finally:
        scene.show_teleop_hand = show
        session.loop.on_step = on_step
    errors = []
    for step in list(steps):
        if step.command.state != "engaged":
            continue
        truth, _ = retarget_frame(operator.keypoints_at(cams.elapsed(step.sent_time)), np.ones(21, bool), params)
        errors.append(np.linalg.norm(model.fk(step.after.robot.q[None])[0, :3, 3] - truth[:3, 3]))
    errors = np.asarray(errors)
    drawn = [np.nanmedian(np.linalg.norm(kp - operator.keypoints_at(cams.elapsed(t)), axis=1))
             for t, kp in draws if t is not None and len(kp) == 21]
    engaged = sum(s.command.state == "engaged" for s in steps)
    print(f"hand mode: {engaged}/{len(steps)} engaged steps, TCP to the retargeted wrist median "
          f"{np.median(errors) * 1000:.1f} mm, p95 {np.percentile(errors, 95) * 1000:.1f} mm, max "
          f"{errors.max() * 1000:.1f} mm; {len(draws)} hand skeletons drawn, "
          f"{(len(draws) - 1) / max(1e-9, draws[-1][0] - draws[0][0]):.1f} per second of capture time, "
          f"median {np.median(drawn) * 1000:.1f} mm from the true hand")
    assert engaged >= 0.8 * len(steps)
    assert np.median(errors) < HAND_TRACKING_MEDIAN_M and np.percentile(errors, 95) < HAND_TRACKING_P95_M
    assert len(draws) >= 10 and len({t for t, _ in draws}) == len(draws)  # redrawn for each new capture
    assert np.median(drawn) < HAND_DRAWN_MEDIAN_M
    assert scene._teleop_hand and scene._teleop_hand[0].visible
    info = service.teleop.stop(sid)
    assert info.hand_keypoints is None
    wait_for(lambda: scene.teleop_hand_shown is None, 30, "the hand skeleton to be removed with the session")
    assert not scene._teleop_hand
    assert service.episodes.get(info.episode_id).sim_success  # the operator closed the laptop through the robot
