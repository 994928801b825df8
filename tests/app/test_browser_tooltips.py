"""The studio's hint tooltips in a real browser (headless Chromium, slow): each one
shows while the pointer rests on its control and is gone once the pointer moves away.

Issue 13 reported tooltips "stuck" over the panel header and the Play button after
using the studio in headless Chromium. Driving every kind of hinted control here
(dropdown and its popup, slider drag, checkbox, the header's settings icon, Play /
Pause, panel scrolls, a control disabled or given new options while hovered), no
tooltip outlived the pointer. What does stay up is the tooltip of the control a
WebDriver last clicked or dragged, because its virtual pointer stays there: the Demo
dropdown's (drawn above it, over the E-STOP and the header) and the s*/S slider's
(four lines tall, over the controls above it) appear in every later screenshot until
the pointer moves. The test performs those steps and, after each, moves the pointer
to the 3D view: no tooltip may remain.
"""
from __future__ import annotations

import pytest

from tests.app.test_browser import (  # noqa: F401  (browser_studio is a fixture)
    ARTIFACTS,
    DISMISS_NOTIFICATIONS_JS,
    browser_studio,
    choose,
    element,
    move_slider_to,
    open_studio,
    wait_for,
)

pytestmark = pytest.mark.slow

#: Texts of the Mantine tooltips in the page that are rendered (viser draws hints with
#: Mantine's Tooltip in a portal; a closed one is unmounted after its fade).
TOOLTIPS_JS = """
return [...document.querySelectorAll('[role=tooltip], .mantine-Tooltip-tooltip')]
  .filter(e => e.getClientRects().length > 0 && getComputedStyle(e).visibility !== 'hidden'
               && parseFloat(getComputedStyle(e).opacity) > 0)
  .map(e => e.textContent.trim());
"""


def test_hint_tooltips_close_when_the_pointer_moves_away(browser_studio) -> None:  # noqa: F811
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    driver, viewer, _, real_id = browser_studio
    open_studio(driver, viewer)
    driver.execute_script(DISMISS_NOTIFICATIONS_JS)

    def tooltips() -> list[str]:
        return driver.execute_script(TOOLTIPS_JS)

    def shows(hint: str) -> None:
        wait_for(lambda: any(t.startswith(hint) for t in tooltips()), 15, f"the tooltip {hint!r}")

    def move_away(step: str) -> None:
        """Pointer to the 3D view, left of the panel; then no tooltip may be left."""
        canvas = driver.find_element(By.TAG_NAME, "canvas")
        ActionChains(driver).move_to_element_with_offset(canvas, -canvas.size["width"] // 4, 0).perform()
        try:
            wait_for(lambda: not tooltips(), 10, f"no tooltip after {step}")
        except AssertionError:
            driver.save_screenshot(str(ARTIFACTS / f"tooltip-left-after-{step}.png"))
            raise AssertionError(f"after {step} and moving the pointer away, still shown: {tooltips()}") from None

    def hover(handle) -> None:
        target = element(driver, handle)
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", target)
        ActionChains(driver).move_to_element(target).perform()

    # the Demo dropdown: open it, pick the real demo (the panel below it re-renders)
    picker = viewer.demo.picker
    choose(driver, picker.handle, picker.label_of(real_id))
    wait_for(lambda: viewer.ctx.selection.demo_id == real_id, 30, "the real demo to be selected")
    shows("the demonstration to inspect")  # the pointer still rests on the dropdown
    move_away("picking a demo")

    # the s*/S slider: drag its thumb (the tooltip is hidden while dragging, shown after)
    move_slider_to(driver, viewer.refine.noise, 0.8)
    wait_for(lambda: abs(viewer.refine.noise.value - 0.8) < 0.05, 15, "the slider value to reach the server")
    shows("noise level k")
    move_away("dragging s*/S")
    assert viewer.wait_idle(60)

    # the Method dropdown: hover until its tooltip shows, click an option in the popup
    hover(viewer.refine.method)
    shows("kinematic: k = 0")
    ActionChains(driver).click().perform()
    option = wait_for(lambda: [o for o in driver.find_elements(By.CSS_SELECTOR, "[role=option]")
                               if o.text.strip() == "demodiffusion"], 15, "the Method options")[0]
    ActionChains(driver).move_to_element(option).click().perform()
    move_away("choosing a method")

    # a checkbox: hover, click twice (back to off)
    hover(viewer.teleop.assist)
    shows("refine the live retargeted chunk")
    ActionChains(driver).click().pause(0.3).click().perform()
    move_away("toggling a checkbox")
    assert viewer.teleop.assist.value is False

    # the header's settings icon: into the settings view and back
    for label, svg in (("Configuration & diagnostics", "adjustments"), ("Return to GUI", "arrow-back")):
        icon = wait_for(lambda selector=f".tabler-icon-{svg}": driver.execute_script(
            "return document.querySelector(arguments[0])?.closest('button')", selector),
            15, f"the header's {label!r} icon")
        ActionChains(driver).move_to_element(icon).perform()
        shows(label)
        ActionChains(driver).click().perform()
    move_away("the header's settings icon")

    # Play, then Pause (the button changes label and icon under the pointer)
    hover(viewer.timeline.play)
    ActionChains(driver).click().pause(1.0).click().perform()
    move_away("Play / Pause")
    driver.save_screenshot(str(ARTIFACTS / "tooltips-none-left.png"))
    assert not viewer.errors, viewer.errors
