"""The Scene folder of the Demo panel: where the task's objects stand for this demo.

An imported real demo was recorded against real objects the simulated scene does not
know. Here the operator places and turns them: a transform gizmo on the chosen object
(x, y on the table and the turn about z) moves it in the 3D view; *Fit scene to hand
path* puts it where the service's fit says the hand met it (close_laptop: the finger
pads' closing arc about the lid's hinge, with the fit's RMS error); *Save placement*
stores it as the demo's scene edit (`DemoEdits.scene`, non-destructive), after which
the preview, Execute and every replay use that scene; *Reset to nominal* goes back to
the demo's own layout.
"""
from __future__ import annotations

import numpy as np
import viser

from app.studio.panels.common import StudioContext
from demodiffusion_core.errors import ValidationError

#: The one line the panel keeps saying about how a scene is fitted.
FIT_NOTE = ("*Fit*: least squares of the finger pads' closing path to the arc the lid's contact sweeps about its "
            "hinge (hinge on the table at the simulated laptop's height; contact taken mid-lid). The bundled real "
            "demo's scene was fitted so when the examples were made. close_laptop only; place other tasks by hand.")


def _yaw_wxyz(yaw_rad: float) -> tuple[float, float, float, float]:
    return (float(np.cos(yaw_rad / 2)), 0.0, 0.0, float(np.sin(yaw_rad / 2)))


def _pose(xyz, yaw_rad: float) -> np.ndarray:
    """(4, 4) the pose at (3,) `xyz` turned by `yaw_rad` about z."""
    T = np.eye(4)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = xyz
    return T


def _yaw_of(wxyz) -> float:
    """The turn about z, radians, of a (w, x, y, z) quaternion."""
    w, x, y, z = (float(v) for v in wxyz)
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


class ScenePanel:
    """The Scene folder (built inside the Demo folder).

    Attributes:
        placements: object name -> {"xyz", "yaw_deg"} as the gizmo shows it now.
        last_fit: the last `SceneSuggestion` computed, or None.
    """

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi) -> None:
        self.ctx = ctx
        self.placements: dict[str, dict] = {}
        self._laid_out: dict[str, dict] = {}
        self.last_fit = None
        with gui.add_folder("Scene", expand_by_default=True):
            self.info = gui.add_markdown("Pick a demo to place its task's objects.")
            self.object = gui.add_dropdown("Object", ("(none)",), initial_value="(none)",
                                           hint="the task object the gizmo moves")
            self.fit = gui.add_button("Fit scene to hand path", icon=viser.Icon.WAND,
                                      hint="where the hand met the object (close_laptop: the lid's arc); not saved yet")
            self.save = gui.add_button("Save placement", icon=viser.Icon.DEVICE_FLOPPY,
                                       hint="store the placement with the demo (an edit; the input is unchanged)")
            self.reset = gui.add_button("Reset to nominal", icon=viser.Icon.ARROW_BACK_UP,
                                        hint="drop the placement: the demo's own layout")
            gui.add_markdown(FIT_NOTE)
        self.gizmo = ctx.server.scene.add_transform_controls(
            "/scene_placement/gizmo", scale=0.25, active_axes=(True, True, False), disable_sliders=False,
            depth_test=False, visible=False)
        self.gizmo.on_update(ctx.guard("Scene gizmo", self._dragged))
        self.object.on_update(ctx.guard("Scene object", lambda event: self._put_gizmo()))
        self.fit.on_click(ctx.guard("Fit scene", self._fit))
        self.save.on_click(ctx.guard("Save placement", self._save))
        self.reset.on_click(ctx.guard("Reset placement", self._reset))
        ctx.on("demo", self._shown)
        ctx.on("deselected", lambda demo_id: self._clear())

    # ------------------------------------------------------------------ state

    def _shown(self, data) -> None:
        """A demo was drawn (its `DemoData`): its layout's objects become the gizmo's placements."""
        self._laid_out = {p["name"]: {"xyz": [float(v) for v in p["pos"]], "yaw_deg": float(np.degrees(p["yaw"]))}
                          for p in data.layout["objects"]}
        self.placements = {k: dict(v) for k, v in self._laid_out.items()}
        names = tuple(self.placements) or ("(none)",)
        keep = self.object.value if self.object.value in names else names[0]
        self.object.options = names
        self.object.value = keep
        self.info.content = self._describe(data.info.edits.scene)
        self._put_gizmo()

    def _clear(self) -> None:
        self.placements, self._laid_out, self.last_fit = {}, {}, None
        self.gizmo.visible = False
        self.info.content = "Pick a demo to place its task's objects."

    def _describe(self, stored: dict, note: str = "") -> str:
        lines = []
        for name, p in self.placements.items():
            x, y, z = p["xyz"]
            lines.append(f"`{name}` at ({x:.3f}, {y:.3f}, {z:.3f}) m, yaw {p['yaw_deg']:.1f} deg")
        source = "placed (stored edit)" if stored else "the demo's own layout (nominal)"
        return "  \n".join([f"**Scene:** {source}"] + lines + ([note] if note else []))

    def _put_gizmo(self) -> None:
        name = self.object.value
        p = self.placements.get(name)
        if p is None:
            self.gizmo.visible = False
            return
        self.gizmo.position = tuple(p["xyz"])
        self.gizmo.wxyz = _yaw_wxyz(np.radians(p["yaw_deg"]))
        self.gizmo.visible = True

    def _show_placement(self, name: str) -> None:
        """Move the object's bodies in the 3D view from where the layout put them."""
        laid, now = self._laid_out.get(name), self.placements.get(name)
        if laid is None or now is None:
            return
        delta = _pose(now["xyz"], np.radians(now["yaw_deg"])) @ np.linalg.inv(
            _pose(laid["xyz"], np.radians(laid["yaw_deg"])))
        self.ctx.scene.move_object(name, delta)

    # ------------------------------------------------------------------ actions

    def _dragged(self, event) -> None:
        """The gizmo moved (a viser TransformControlsEvent): the object follows, unsaved."""
        handle = event.target
        name = self.object.value
        if name not in self.placements:
            return
        z = self.placements[name]["xyz"][2]  # the gizmo moves on the table and turns about z only
        x, y = (float(v) for v in handle.position[:2])
        self.placements[name] = {"xyz": [x, y, z], "yaw_deg": float(np.degrees(_yaw_of(handle.wxyz)))}
        self._show_placement(name)
        self.info.content = self._describe({}, "*moved here, not saved yet*")

    def _demo_id(self) -> str:
        demo_id = self.ctx.selection.demo_id
        if demo_id is None:
            raise ValidationError("no demo selected; pick one to place its objects")
        return demo_id

    def _fit(self, event: viser.GuiEvent) -> None:
        fit = self.ctx.service.fit_scene(self._demo_id())
        self.last_fit = fit
        for name, p in fit.placement.items():
            self.placements[name] = p.model_dump(mode="json")
            self._show_placement(name)
        self._put_gizmo()
        used = fit.frames_used
        note = (f"**Fitted** (not saved yet): RMS {fit.rms_mm:.1f} mm over frames {used[0]}-{used[-1]} "
                f"({len(used)} used)")
        d = fit.details
        if "contact_radius_m" in d:
            note += (f"; contact {100 * d['contact_radius_m']:.1f} cm from the hinge, lid from "
                     f"{d['lid_angle_first_deg']:.0f} to {d['lid_angle_last_deg']:.0f} deg; the hand shut it "
                     f"{d['shut_height_offset_mm']:+.0f} mm from the simulated lid's top")
        self.info.content = self._describe({}, note)
        self.ctx.notify(event.client, "Scene fitted", f"RMS {fit.rms_mm:.1f} mm; Save placement to use it")

    def _save(self, event: viser.GuiEvent) -> None:
        from app.studio.panels.demo import show_demo
        from server.schemas import DemoEditsPatch, ObjectPlacement

        demo_id = self._demo_id()
        scene = {name: ObjectPlacement(xyz=tuple(p["xyz"]), yaw_deg=p["yaw_deg"]) for name, p in self.placements.items()}
        self.ctx.service.edit_demo(demo_id, DemoEditsPatch(scene=scene))
        show_demo(self.ctx, demo_id)
        self.ctx.notify(event.client, "Placement saved", "the preview, Execute and replays use this scene")

    def _reset(self, event: viser.GuiEvent) -> None:
        from app.studio.panels.demo import show_demo
        from server.schemas import DemoEditsPatch

        demo_id = self._demo_id()
        self.ctx.service.edit_demo(demo_id, DemoEditsPatch(scene={}))
        show_demo(self.ctx, demo_id)
        self.ctx.notify(event.client, "Placement reset", "the demo's own layout")
