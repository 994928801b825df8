"""The close_laptop scene fit (`sim.scene_fit`) against synthetic ground truth: the
synthetic human closes a laptop placed off its nominal pose (shifted and turned), and
the fit recovers that placement from the captured hand alone.

Tolerances, measured over 40 such scenes (x +-6 cm, y +-8 cm, yaw +-15 deg, lid
95-112 deg; `HumanDemoParams()`: 5 mm grasp jitter, tracking noise and a glitch burst):
position error median 8.4 mm, p95 17.6 mm, max 23.1 mm; yaw error median 0.17 deg,
max 1.4 deg (`python -m bench.real_demo_scene --synthetic 40`). A clean capture (`HumanDemoParams().clean()`: no noise, no jitter): 1.2-2.1
mm and under 0.01 deg (what is left is the chords between the hand's keyframes, 15 deg
apart, against the arc).
"""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.sim.human import HumanDemoParams, synthesize_demo
from demodiffusion_core.sim.scene_fit import NoSceneFit, fit_scene, hinge_residuals
from demodiffusion_core.sim.task import Layout, Placement
from demodiffusion_core.sim.tasks import make_task

#: (position m, yaw deg) tolerances: clean capture, default capture (see the module docstring).
CLEAN_TOLERANCE = (0.004, 0.2)
NOISY_TOLERANCE = (0.025, 2.0)


def _shifted_demo(params: HumanDemoParams, seed: int, pos=(0.575, -0.06, 0.0), yaw_deg=-12.0, lid_deg=100.0):
    layout = Layout((Placement("laptop", pos, np.radians(yaw_deg)),), params=(("lid_angle", np.radians(lid_deg)),))
    return synthesize_demo(make_task("close_laptop"), params, np.random.default_rng(seed), layout=layout), layout


@pytest.mark.parametrize("params, tolerance", [(HumanDemoParams().clean(), CLEAN_TOLERANCE),
                                               (HumanDemoParams(), NOISY_TOLERANCE)], ids=["clean", "default"])
def test_the_fit_recovers_a_shifted_and_turned_laptop(params, tolerance) -> None:
    demo, layout = _shifted_demo(params, seed=3)
    truth = layout.placement("laptop")
    fit = fit_scene("close_laptop", demo.hand)
    (laptop,) = fit.placements
    assert laptop.name == "laptop" and laptop.pos[2] == 0.0
    position_error = np.hypot(laptop.pos[0] - truth.pos[0], laptop.pos[1] - truth.pos[1])
    yaw_error = abs(np.degrees(laptop.yaw - truth.yaw))
    assert position_error < tolerance[0], (laptop, truth)
    assert yaw_error < tolerance[1], (laptop, truth)
    # the frames used are the closing arc: from the first contact to the shut lid (a few
    # frames of the slow final approach lie within millimetres of the arc too)
    used, contacts = np.asarray(fit.frames_used), demo.contact_frames
    on_arc = (used >= contacts[0]) & (used <= contacts[-1])
    arc_frames = contacts[-2] - contacts[0]  # the last contact is the press on the shut lid, held in place
    assert on_arc.mean() > 0.85 and on_arc.sum() > 0.85 * arc_frames, (used, contacts)
    # the stated error is the used frames' RMS distance from the fitted arc
    assert 0 < fit.rms_mm < 10
    assert fit.details["lid_angle_first_deg"] == pytest.approx(100.0, abs=6.0)


def test_the_nominal_scene_is_found_where_the_task_puts_it() -> None:
    demo = synthesize_demo(make_task("close_laptop"), HumanDemoParams().clean(), np.random.default_rng(0))
    (laptop,) = fit_scene("close_laptop", demo.hand).placements
    np.testing.assert_allclose(laptop.pos, (0.52, 0.0, 0.0), atol=CLEAN_TOLERANCE[0])


def test_residuals_vanish_on_an_exact_arc() -> None:
    """Points turned about a known hinge give zero residuals at the true parameters."""
    hinge, yaw, rho, hz = np.array([0.7, 0.05]), np.radians(20.0), 0.15, 0.0215
    ex, ey = np.array([np.cos(yaw), np.sin(yaw), 0.0]), np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    theta = np.radians(np.linspace(100, 0, 30))
    points = np.r_[hinge, hz] + rho * (-np.cos(theta)[:, None] * ex + np.sin(theta)[:, None] * [0, 0, 1.0])
    np.testing.assert_allclose(hinge_residuals(np.r_[hinge, yaw, rho], points, hz), 0.0, atol=1e-12)
    assert np.abs(hinge_residuals(np.r_[hinge + [0.01, 0.0], yaw, rho], points, hz)).max() > 5e-3
    assert np.allclose(points @ ey, np.r_[hinge, 0.0] @ ey)


def test_no_fit_for_a_task_without_one_or_a_path_without_an_arc() -> None:
    demo = synthesize_demo(make_task("pick_bear"), HumanDemoParams().clean(), np.random.default_rng(0))
    with pytest.raises(NoSceneFit, match="no placement fit for task 'pick_bear'"):
        fit_scene("pick_bear", demo.hand)
    with pytest.raises(NoSceneFit, match="turn from"):
        fit_scene("close_laptop", demo.hand)  # a bear pick is no lid closing
