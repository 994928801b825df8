"""One colour scheme and one legend for the paths, and the Refine panel's note when the
refined gripper schedule is not the demo's."""
from __future__ import annotations

import re

from app.studio.panels.refine import gripper_note
from app.studio.scene import legend_html
from demodiffusion_core.evaluation import path_style as style


def test_the_gripper_note_names_both_schedules() -> None:
    assert gripper_note([0.0] * 282, [0.0] * 282) == ""
    assert gripper_note([0.0] * 282, [0.0] * 275 + [1.0] * 7) == ""  # 2.5 % of frames: within the tolerance
    note = gripper_note([0.0] * 282, [1.0] * 273 + [0.0] * 9)
    assert "closed in 273 of 282 frames, the demo's in 0" in note


def test_the_legend_shows_every_path_colour_once() -> None:
    html = legend_html()
    colours = re.findall(r"background:rgb\((\d+), (\d+), (\d+)\)", html)
    drawn = {tuple(int(c) for c in rgb) for rgb in colours}
    expected = {style.RETARGETED, style.RETARGETED_CLOSED, style.REFINED, style.REFINED_CLOSED, style.EXECUTED,
                style.EXECUTED_CLOSED, style.PRIOR, style.PRIOR_CLOSED, style.HAND}
    assert drawn == expected and len(colours) == len(expected)
    for words in ("retargeted", "refined preview", "executed", "prior", "gripper closed"):
        assert words in html
