"""The studio in a real browser: Debian's headless Chromium driven by Selenium.

The test starts everything itself: a StudioService on a temp folder (tiny policy,
the authors' closelaptop demo plus a short excerpt of it), the viser viewer on a free
port, and Chromium with a fresh profile. It picks the real demo in the Demo dropdown,
moves the s*/S slider, clicks Execute, and checks each effect on the server side (the
scene's refined path, the rollout record) and in the page (the rollout in the history).
Screenshots of every step go to tests/artifacts/browser/ (git-ignored).

Run as a script to make the README's screenshot with the bundled policy:
    .venv/bin/python -m tests.app.test_browser docs/studio.png
"""
from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "browser"
#: The flags known to work here (DESIGN.md section 7).
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--enable-unsafe-swiftshader")
#: Small enough that software WebGL leaves the page's main thread time for the driver.
WINDOW = "--window-size=1200,800"
#: Closes every notification (the "software WebGL" one, for the README's screenshot).
DISMISS_NOTIFICATIONS_JS = "document.querySelectorAll('[class*=\"Notification-closeButton\"]').forEach(b => b.click());"
#: Clicks the listbox option whose text is arguments[0]; returns whether it found one.
CLICK_OPTION_JS = """
const option = [...document.querySelectorAll('[role=option]')].find(o => o.textContent.trim() === arguments[0]);
if (option) { option.click(); return true; }
return false;
"""

#: The release demo shipped with the package (for the bad-upload test's file).
BUNDLED_REAL_DEMO = Path(__file__).resolve().parents[2] / "demodiffusion_core" / "data" / "closelaptop_righthand_3d_keypoints.npy"

pytestmark = pytest.mark.slow


def start_chromium(profile: Path, window: str = WINDOW):
    """A Selenium-driven headless Chromium with a fresh profile folder.

    With software WebGL (SwiftShader) every driver command waits for the page's
    busy main thread (seconds each on a loaded 2-core machine), so the helpers
    below use as few commands as they can."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(window)
    options.add_argument(f"--user-data-dir={profile}")
    return webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)


def wait_for(condition, timeout: float, what: str, poll: float = 0.1):
    """Poll `condition()` until it returns a truthy value; fail naming `what`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def element(driver, handle):
    """The DOM element of a viser GUI handle (viser gives it the handle's uuid as id)."""
    from selenium.webdriver.common.by import By

    return driver.find_element(By.ID, handle._impl.uuid)


def choose(driver, dropdown, label: str) -> None:
    """Open a viser dropdown in the page and click the option `label`."""
    element(driver, dropdown).click()
    wait_for(lambda: driver.execute_script(CLICK_OPTION_JS, label), 60, f"option {label!r}", poll=0.5)


def move_slider_to(driver, slider, value: float) -> None:
    """Drag a viser slider's thumb to `value` with the mouse, as a user does.

    (A single click on the track stopped registering in headless Chromium once the Demo
    panel grew; dragging the thumb works, and is what a user scrubbing does.)"""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    track = element(driver, slider)
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", track)
    thumb = track.find_element(By.CSS_SELECTOR, "[role=slider]")
    dx = int((value - slider.value) / (slider.max - slider.min) * track.size["width"])
    ActionChains(driver).click_and_hold(thumb).move_by_offset(dx // 2, 0).move_by_offset(dx - dx // 2, 0) \
        .release().perform()


def open_studio(driver, viewer) -> None:
    from selenium.webdriver.common.by import By

    driver.get(viewer.url)
    wait_for(lambda: viewer.server.get_clients(), 30, "the page to connect to viser")
    wait_for(lambda: driver.find_elements(By.ID, viewer.execute.button._impl.uuid), 30, "the Execute button")


@pytest.fixture(scope="module")
def browser_studio(tmp_path_factory, real_demo_path):
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.skip(f"needs Debian's chromium and chromium-driver ({CHROMIUM}, {CHROMEDRIVER}); "
                    "apt-get install chromium chromium-driver")
    from app.studio import launch_viewer
    from tests.app.studio_support import studio_service

    root = tmp_path_factory.mktemp("browser")
    service, real_id = studio_service(root, real_demo_path)
    excerpt = np.load(real_demo_path)[:60]
    buf = root / "excerpt.npy"
    np.save(buf, excerpt)
    short = service.import_demo(buf.read_bytes(), "excerpt.npy", "close_laptop", name="closelaptop excerpt")
    viewer = launch_viewer(service, port=0)
    wait_for(lambda: viewer.ctx.selection.demo_id, 60, "the viewer to open a demo")
    viewer.pick_demo(short.id)  # the browser then picks the real one
    assert viewer.wait_idle(60)
    driver = start_chromium(root / "chromium-profile")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    yield driver, viewer, service, real_id
    driver.quit()
    viewer.close()
    service.close()


def test_pick_scrub_execute_in_the_browser(browser_studio) -> None:
    driver, viewer, service, real_id = browser_studio
    shots = []

    start = time.monotonic()

    def shot(name: str, show=None) -> None:
        if show is not None:  # scroll the panel to the GUI element the step is about
            driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", element(driver, show))
        path = ARTIFACTS / f"{len(shots) + 1:02d}-{name}.png"
        driver.save_screenshot(str(path))
        shots.append(path)
        print(f"{time.monotonic() - start:6.1f} s  {path}")

    open_studio(driver, viewer)
    shot("opened")

    # pick the real closelaptop demo in the Demo dropdown
    label = viewer.demo.picker.label_of(real_id)
    choose(driver, viewer.demo.picker.handle, label)
    wait_for(lambda: viewer.ctx.selection.demo_id == real_id and viewer.scene.track.num_frames == 282, 30,
             "the real demo (282 frames) to be drawn")
    assert viewer.wait_idle(60)
    shot("real-demo")
    before = viewer.scene.refined_points.copy()
    redraws = viewer.scene.redraws

    # drag the s*/S slider from 0.4 to 0.8
    move_slider_to(driver, viewer.refine.noise, 0.8)
    try:
        wait_for(lambda: abs(viewer.refine.noise.value - 0.8) < 0.05, 10, "the slider value to reach the server")
    except AssertionError as exc:
        shot("slider-not-moved")
        raise AssertionError(f"{exc}: it is {viewer.refine.noise.value}") from None
    wait_for(lambda: viewer.scene.redraws > redraws, 30, "the refined path to be redrawn")

    def drawn_matches_slider() -> bool:  # a drag sends several values; wait for the last one's drawing
        assert viewer.wait_idle(60)
        drawn = viewer.ctx.selection.preview
        return drawn is not None and drawn.noise_level == viewer.refine.noise_level

    wait_for(drawn_matches_slider, 30, "the drawn path to be the slider's last value")
    after = viewer.scene.refined_points
    assert after.shape == before.shape and np.abs(after - before).max() > 1e-3, "the refined path did not change"
    k = viewer.refine.noise_level
    expected = service.preview(real_id, method="demodiffusion", noise_level=k, seed=0)
    np.testing.assert_allclose(after[:, 0], np.asarray(expected.refined_tcp)[:-1], atol=1e-6)
    shot("slider-moved", viewer.refine.noise)

    # click Execute; the rollout runs, finishes and appears in the history
    known = {r.id for r in service.list_rollouts()}
    element(driver, viewer.execute.button).click()
    new = wait_for(lambda: [r for r in service.list_rollouts() if r.id not in known], 20, "a rollout to start")[0]
    wait_for(lambda: viewer.execute.camera.visible, 60, "the policy camera view")
    shot("rollout-running", viewer.execute.button)
    done = wait_for(lambda: (r := service.get_rollout(new.id)).state in ("succeeded", "failed") and r, 240,
                    "the rollout to finish")
    assert done.state == "succeeded" and done.steps == 281
    wait_for(lambda: viewer.execute.result.content.startswith(("**success**", "**failure**")), 30, "the result")
    history = element(driver, viewer.rollouts.picker.handle)
    wait_for(lambda: new.id[-4:] in (history.get_attribute("value") or ""), 30, "the rollout in the history")
    shot("rollout-done", viewer.rollouts.picker.handle)
    assert not viewer.errors, viewer.errors


def visible_texts(driver, selector: str) -> list[str]:
    """Texts of the elements matching `selector` that are displayed."""
    return driver.execute_script(
        "return [...document.querySelectorAll(arguments[0])].filter(e => e.offsetParent !== null)"
        ".map(e => e.textContent)", selector)


def test_legend_upload_verdict_and_deselection_in_the_browser(browser_studio, tmp_path) -> None:
    """The legend is in the page; a refused upload shows one notification (the studio's
    verdict, no 'File uploaded successfully.' beside it), and choosing the same file again
    is refused again; a demo deleted through the service (as the REST API does) is
    deselected in the page with a notice."""
    from selenium.webdriver.common.by import By

    driver, viewer, service, real_id = browser_studio
    open_studio(driver, viewer)
    driver.execute_script(DISMISS_NOTIFICATIONS_JS)
    legend = wait_for(lambda: driver.find_elements(By.ID, "path-legend"), 30, "the legend")[0]
    assert "refined preview" in legend.get_attribute("textContent")
    from app.studio.scene import legend_html

    assert len(legend.find_elements(By.CSS_SELECTOR, "span")) == legend_html().count("<span") == 9  # one swatch a row

    # a refused upload, twice with the same file
    bad = tmp_path / "millimetres.npy"
    np.save(bad, np.round(np.load(BUNDLED_REAL_DEMO) * 1000).astype(np.int64))
    file_input = driver.find_element(By.ID, f"file_upload_{viewer.demo.upload._impl.uuid}")
    for attempt in (1, 2):
        before = len(viewer.errors)
        # what the upload button's click does before it opens the file chooser (viser's
        # client), so that choosing the same file again is a change
        driver.execute_script("arguments[0].value = arguments[0].defaultValue;", file_input)
        file_input.send_keys(str(bad))
        wait_for(lambda: len(viewer.errors) > before, 60, f"upload {attempt} to be refused")
        assert "millimetres" in viewer.errors[-1] and "Error:" not in viewer.errors[-1]
        titles = wait_for(lambda: [t for t in visible_texts(driver, "[class*=Notification-title]")
                                   if "Import demo failed" in t], 30, "the refusal in the page")
        assert titles
        time.sleep(1.0)
        texts = visible_texts(driver, "[class*=Notification-root]")
        assert not any("uploaded successfully" in t for t in texts), texts
        driver.save_screenshot(str(ARTIFACTS / f"07-upload-refused-{attempt}.png"))
        driver.execute_script(DISMISS_NOTIFICATIONS_JS)

    # the selected demo is deleted elsewhere
    doomed = service.import_demo(Path(BUNDLED_REAL_DEMO).read_bytes(), "doomed.npy", "close_laptop", name="doomed")
    viewer.pick_demo(doomed.id)
    assert viewer.wait_idle(60)
    service.delete_demo(doomed.id)
    wait_for(lambda: [t for t in visible_texts(driver, "[class*=Notification-title]") if "Demo removed" in t], 30,
             "the notice that the demo was removed")
    wait_for(lambda: element(driver, viewer.demo.picker.handle).get_attribute("value") == "(pick a demo)", 30,
             "the Demo dropdown to be cleared")
    assert viewer.ctx.selection.demo_id is None
    driver.save_screenshot(str(ARTIFACTS / "08-demo-deselected.png"))


def make_readme_screenshot(out: Path) -> None:
    """The studio mid-rollout with the bundled policy, saved to `out`."""
    from app.studio import launch_viewer
    from server.service import ServiceConfig, StudioService

    root = Path(tempfile.mkdtemp(prefix="studio-shot-"))
    service = StudioService(ServiceConfig(data_dir=root / "recordings"))
    service.start()
    viewer = launch_viewer(service, port=0)
    driver = start_chromium(root / "profile", "--window-size=1600,900")
    try:
        wait_for(lambda: viewer.ctx.selection.demo_id, 300, "the example demos")
        viewer.set_noise_level(0.4)
        assert viewer.wait_idle(120)
        viewer.server.initial_camera.position = (1.45, -0.2, 0.8)  # in front, between the capture cameras
        viewer.server.initial_camera.look_at = (0.45, 0.0, 0.15)
        open_studio(driver, viewer)
        time.sleep(3.0)
        driver.execute_script(DISMISS_NOTIFICATIONS_JS)
        button = element(driver, viewer.execute.button)
        driver.execute_script("arguments[0].scrollIntoView({block: 'start'})", button)
        button.click()
        wait_for(lambda: viewer.execute.progress.value > 40 and viewer.execute.camera.visible, 600,
                 "the rollout to be under way", poll=0.05)
        out.parent.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(out))
        print(f"wrote {out}")
    finally:
        driver.quit()
        viewer.close()
        service.close()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    make_readme_screenshot(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/studio.png"))


def test_landing_page_links_the_studio_and_shows_status(browser_studio) -> None:
    import socket
    import threading

    import uvicorn
    from selenium.webdriver.common.by import By

    from server.api import create_app

    driver, viewer, service, _ = browser_studio
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    api = uvicorn.Server(uvicorn.Config(create_app(service, token=None), host="127.0.0.1", port=port,
                                        log_level="warning"))
    thread = threading.Thread(target=api.run, daemon=True)
    thread.start()
    try:
        wait_for(lambda: api.started, 30, "the API server")
        driver.get(f"http://127.0.0.1:{port}/?viser={viewer.port}")
        health = wait_for(lambda: (t := driver.find_element(By.ID, "health").text) != "loading…" and t, 30, "health")
        assert health.startswith("ok · version") and "2 demos" in health, health
        tasks = wait_for(lambda: (t := driver.find_element(By.ID, "tasks").text) != "loading…" and t, 30, "tasks")
        assert all(task.name in tasks for task in service.tasks())
        policies = driver.find_element(By.ID, "policies").text
        assert "tiny" in policies, policies
        links = {a.get_attribute("id"): a.get_attribute("href") for a in driver.find_elements(By.CSS_SELECTOR, "nav a")}
        assert links["studio-link"] == f"http://127.0.0.1:{viewer.port}/"
        assert links["docs-link"] == f"http://127.0.0.1:{port}/docs"
        assert links["demos-link"] == f"http://127.0.0.1:{port}/api/demos"
        assert links["rollouts-link"] == f"http://127.0.0.1:{port}/api/rollouts"
        driver.save_screenshot(str(ARTIFACTS / "06-landing-page.png"))
    finally:
        api.should_exit = True
        thread.join(10)
