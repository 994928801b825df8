"""A demo's scene: where the task's objects stand when the demo is used.

`DemoEdits.scene` (object name -> `ObjectPlacement`) is a non-destructive edit like
the others. Every use of a demo builds its scene from `placed_layout(meta layout,
scene)`: the service's preview (the initial object state), rollouts (the simulated
`TaskEnv`, hence the MCAP world) and the studio's 3D scene all read the one layout
the service derives (`StudioService._Derived.layout`).

`check_scene` refuses names that are not the task's objects and positions outside
the robot's workspace (the safety layer's box in x and y, `robot.safety.WorkspaceBox`;
0-30 cm above the table top), naming what was wrong.

`suggest_scene` is the fit of `demodiffusion_core.sim.scene_fit` (close_laptop: the
finger pads' closing arc about the hinge) as a REST answer (`SceneSuggestion`).
"""
from __future__ import annotations

import copy

import numpy as np
from pydantic import Field

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.types import HandTrajectory, RetargetParams
from server.schemas import ObjectPlacement, _Model

#: Highest an object's reference point may be above the table top, metres.
MAX_HEIGHT_M = 0.3


class SceneSuggestion(_Model):
    """A suggested placement of the demo's task objects (`POST /api/demos/{id}/fit-scene`)."""

    demo_id: str
    task: str
    placement: dict[str, ObjectPlacement] = Field(description="object name -> placement: PATCH it as edits.scene")
    rms_mm: float = Field(description="RMS distance of the used frames' contact points from the fitted arc, mm")
    frames_used: list[int] = Field(description="frames (of the edited demo) the fit used")
    candidate_frames: list[int] = Field(description="[first, last] frame of the motion searched")
    method: str = Field(description="what was fitted to what")
    details: dict = Field(default_factory=dict, description="task-specific figures (contact radius, lid angles, ...)")
    nominal: dict[str, ObjectPlacement] = Field(description="the demo's own layout (no scene edit), for comparison")


def layout_placements(layout: dict) -> dict[str, ObjectPlacement]:
    """The task objects of a `sim.task.layout_to_dict` dict as placements."""
    return {p["name"]: ObjectPlacement(xyz=tuple(p["pos"]), yaw_deg=float(np.degrees(p.get("yaw", 0.0))))
            for p in layout["objects"]}


def placed_layout(layout: dict, scene: dict[str, ObjectPlacement]) -> dict:
    """`layout` (a `layout_to_dict` dict) with the objects named in `scene` moved and
    turned there; everything else (distractors, parameters such as the lid angle) kept."""
    if not scene:
        return layout
    out = copy.deepcopy(layout)
    for p in out["objects"]:
        if p["name"] in scene:
            placement = scene[p["name"]]
            p["pos"] = [float(v) for v in placement.xyz]
            p["yaw"] = float(np.radians(placement.yaw_deg))
    return out


def check_scene(task: str, scene: dict[str, ObjectPlacement]) -> None:
    """Refuse a scene edit that does not fit `task`.

    Raises:
        ValidationError: an unknown object name, or a position outside the workspace.
    """
    if not scene:
        return
    from demodiffusion_core.robot.safety import WorkspaceBox
    from demodiffusion_core.sim.scene import SceneConfig
    from demodiffusion_core.sim.tasks import make_task

    names = [p.name for p in make_task(task).nominal_layout().objects]
    unknown = sorted(set(scene) - set(names))
    if unknown:
        raise ValidationError(f"scene: object(s) {unknown} are not objects of task {task!r}; expected some of {names}")
    box, top = WorkspaceBox(), SceneConfig().table.top_z
    lower = (box.lower[0], box.lower[1], top)
    upper = (box.upper[0], box.upper[1], top + MAX_HEIGHT_M)
    for name, placement in scene.items():
        for axis, value, lo, hi in zip("xyz", placement.xyz, lower, upper):
            if not lo <= value <= hi:
                raise ValidationError(f"scene: {name} {axis} = {value:.3f} m is outside the robot's workspace; "
                                      f"expected {axis} within [{lo:.2f}, {hi:.2f}] m")


def suggest_scene(demo_id: str, task: str, hand: HandTrajectory, params: RetargetParams,
                  layout: dict) -> SceneSuggestion:
    """Fit `task`'s objects to the (edited) demo's hand path.

    Args:
        hand: the edited hand (trim, hold, nudge applied), before filtering.
        params: its retargeting parameters (the fit filters the hand as they do).
        layout: the demo's own layout (`nominal` in the answer).

    Raises:
        NoSceneFit (a ValidationError, 422): the task has no fit, or no arc was found.
    """
    from demodiffusion_core.hand.filtering import HandFilter
    from demodiffusion_core.sim.scene_fit import fit_scene

    fit = fit_scene(task, hand, HandFilter.of(params)).to_dict()
    suggestion = SceneSuggestion(demo_id=demo_id, nominal=layout_placements(layout), **fit)
    check_scene(task, suggestion.placement)  # a fit outside the workspace is no suggestion
    return suggestion
