"""Refine panel: the s*/S noise level, the method, the seed, and the demo's edits
(variant, closing threshold, trim, nudge, smoothing, tool offset).

Moving the s*/S slider redraws the refined path live. The slider's callback only
queues a `PreviewRequest` (it returns at once); a `LatestWins` worker computes the
newest request with `service.preview` and redraws the refined path, at most one
computation per debounce window, stale requests dropped. Each redraw's latency, from
the slider's on_update to the scene update call returning, goes to `ctx.stats`.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import viser

from app.studio.panels.common import StudioContext
from app.studio.panels.demo import show_demo
from app.studio.scene import legend_html
from app.studio.worker import LatestWins, Submitted
from demodiffusion_core.errors import ValidationError
from server.schemas import DemoEdits

METHODS = ("demodiffusion", "kinematic", "policy")
#: The noise level k = s*/S each method forces (demodiffusion uses the slider's).
FORCED_K = {"kinematic": 0.0, "policy": 1.0}


#: The refined gripper schedule is pointed out when it differs from the demo's in more
#: than this fraction of the frames.
GRIPPER_NOTE_FRACTION = 0.05


def gripper_note(retargeted: list[float], refined: list[float]) -> str:
    """A warning line when the refined gripper closes in other frames than the demo's
    ("" when they agree within `GRIPPER_NOTE_FRACTION` of the frames)."""
    demo = np.asarray(retargeted, dtype=np.float64) >= 0.5
    ref = np.asarray(refined, dtype=np.float64) >= 0.5
    if len(demo) == 0 or len(demo) != len(ref) or np.mean(demo != ref) <= GRIPPER_NOTE_FRACTION:
        return ""
    return (f"  \n⚠️ **the refined gripper differs from the demo's**: closed in {int(ref.sum())} of {len(ref)} "
            f"frames, the demo's in {int(demo.sum())} (the policy's prior, not the human, decides the grasp here)")


@dataclass(frozen=True)
class PreviewRequest:
    """What the refined path is computed for."""

    demo_id: str
    method: str
    noise_level: float
    seed: int
    auto: bool = False  # made by a demo being opened, not by the user's settings


class RefinePanel:
    """The Refine folder of the GUI."""

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi, *, debounce_s: float = 0.06) -> None:
        self.ctx = ctx
        with gui.add_folder("Legend"):
            self.legend = gui.add_html(legend_html())
            self.drawn = gui.add_markdown("drawn: nothing yet")
        with gui.add_folder("Refine"):
            self.method = gui.add_dropdown("Method", METHODS, initial_value="demodiffusion",
                                           hint="kinematic: k = 0 (pure retargeting); policy: k = 1 (the base policy)")
            self.noise = gui.add_slider("s*/S", min=0.0, max=1.0, step=0.05, initial_value=0.4,
                                        hint="noise level k = s*/S: 0 follows the human, 1 is the base policy's prior "
                                             "(the policy runs s* = round(S k) of its S = 20 denoising steps)")
            self.seed = gui.add_number("Seed", 0, min=0, max=2**31 - 1, step=1)
            self.status = gui.add_markdown("Pick a demo to see its refined path.")
            with gui.add_folder("Edits (retargeting)", expand_by_default=False):
                self.variant = gui.add_dropdown("Variant", ("all-fingers", "thumb-index"), initial_value="all-fingers")
                self.close_threshold = gui.add_slider("Closing threshold", min=0.0, max=1.0, step=0.01,
                                                      initial_value=0.8, hint="closed below this fraction of the max opening")
                self.smoothing = gui.add_dropdown("Smoothing", ("zero-phase", "ema", "none"), initial_value="zero-phase")
                self.trim_start = gui.add_number("Trim start (frames)", 0, min=0, step=1)
                self.trim_end = gui.add_number("Trim end (frames)", 0, min=0, step=1)
                self.time_offset = gui.add_number("Hold at start (s)", 0.0, min=0.0, max=30.0, step=0.1)
                self.nudge = gui.add_vector3("Nudge (m)", (0.0, 0.0, 0.0), min=(-1, -1, -1), max=(1, 1, 1), step=0.005)
                self.tool_offset = gui.add_vector3("Tool offset (m)", (0.0, 0.0, 0.0), min=(-0.3, -0.3, -0.3),
                                                   max=(0.3, 0.3, 0.3), step=0.005)
                self.apply = gui.add_button("Apply edits", icon=viser.Icon.CHECK)
        self.worker: LatestWins[PreviewRequest] = LatestWins(
            self._compute_and_draw, self._preview_failed, debounce_s=debounce_s,
            on_drop=self._dropped, name="studio-preview")
        self.noise.on_update(ctx.guard("Change s*/S", self._changed))
        self.method.on_update(ctx.guard("Change method", self._method_changed))
        self.seed.on_update(ctx.guard("Change seed", self._changed))
        self.apply.on_click(ctx.guard("Apply edits", self._apply_edits))
        ctx.on("demo", self._demo_loaded)
        ctx.on("drawn", lambda text: setattr(self.drawn, "content", text))
        ctx.on("deselected", lambda demo_id: setattr(self.status, "content", "Pick a demo to see its refined path."))

    # ------------------------------------------------------------------ values

    @property
    def noise_level(self) -> float:
        return FORCED_K.get(self.method.value, float(self.noise.value))

    def request(self) -> PreviewRequest | None:
        demo_id = self.ctx.selection.demo_id
        if demo_id is None:
            return None
        return PreviewRequest(demo_id, self.method.value, self.noise_level, int(self.seed.value))

    # ------------------------------------------------------------------ callbacks

    def _changed(self, event: viser.GuiEvent) -> None:
        event_time = time.perf_counter()
        request = self.request()
        if request is not None:
            with self.ctx.lock:
                self.ctx.selection.showing = "preview"  # the user asks for the preview again
            self.worker.submit(request, event_time)

    def _method_changed(self, event: viser.GuiEvent) -> None:
        self.noise.disabled = self.method.value in FORCED_K
        self._changed(event)

    def _demo_loaded(self, data) -> None:
        edits = data.info.edits
        self.variant.value = edits.variant
        self.close_threshold.value = float(edits.close_threshold)
        self.smoothing.value = edits.smoothing
        self.trim_start.value = int(edits.trim_start)
        self.trim_end.value = int(edits.trim_end)
        self.time_offset.value = float(edits.time_offset_s)
        self.nudge.value = tuple(float(v) for v in edits.nudge)
        self.tool_offset.value = tuple(float(v) for v in data.info.tool_offset)
        request = self.request()
        if request is not None:
            self.worker.submit(dataclasses.replace(request, auto=True))

    def _apply_edits(self, event: viser.GuiEvent) -> None:
        demo_id = self.ctx.selection.demo_id
        if demo_id is None:
            raise ValidationError("no demo selected; pick one before editing")
        edits = DemoEdits(
            trim_start=int(self.trim_start.value), trim_end=int(self.trim_end.value),
            time_offset_s=float(self.time_offset.value), nudge=tuple(float(v) for v in self.nudge.value),
            smoothing=self.smoothing.value, close_threshold=float(self.close_threshold.value),
            variant=self.variant.value,
            scene=self.ctx.service.get_demo(demo_id).edits.scene,  # the Scene folder's placement stays
            tool_offset=tuple(float(v) for v in self.tool_offset.value),
        )
        info = self.ctx.service.edit_demo(demo_id, edits)
        show_demo(self.ctx, demo_id)
        self.ctx.notify(event.client, "Edits applied", f"{info.name}: {info.frames} frames")

    # ------------------------------------------------------------------ worker side

    def _compute_and_draw(self, item: Submitted[PreviewRequest]) -> None:
        r = item.request
        if r.demo_id != self.ctx.selection.demo_id:  # the demo changed meanwhile
            return
        if r.auto and self.ctx.selection.showing == "rollout":  # a replay is on screen: leave it there
            return
        start = time.perf_counter()
        preview = self.ctx.service.preview(r.demo_id, method=r.method, noise_level=r.noise_level, seed=r.seed)
        computed = time.perf_counter()
        samples = [np.asarray(s, dtype=np.float64) for s in preview.policy_samples]
        closing = [np.asarray(c, dtype=np.float64) for c in preview.policy_samples_gripper]
        self.ctx.scene.show_refined(np.asarray(preview.refined_tcp), np.asarray(preview.refined_gripper), samples,
                                    closing)
        done = time.perf_counter()
        stats = self.ctx.stats
        stats.preview.record(computed - start)
        stats.draw.record(done - computed)
        stats.total.record(done - item.event_time)
        with self.ctx.lock:
            self.ctx.selection.preview = preview
        self.drawn.content = (f"drawn: **refined preview**, k = {preview.noise_level:.2f} "
                              f"(s* = {preview.denoising_steps} of {preview.inference_steps}), seed {preview.seed}")
        source = "cached" if preview.cached else f"preview {1e3 * (computed - start):.0f} ms"
        self.status.content = (f"k = s*/S = **{preview.noise_level:.2f}** (s* = {preview.denoising_steps} of "
                               f"{preview.inference_steps}, {preview.method}) · {preview.chunks} chunks"
                               f" · {source}, redraw {1e3 * (done - item.event_time):.0f} ms"
                               + gripper_note(preview.retargeted_gripper, preview.refined_gripper))
        if r.method == "demodiffusion":  # the other levels of this demo and seed, in idle time
            self.ctx.service.prefetch_previews(r.demo_id, r.seed, r.noise_level)

    def _preview_failed(self, item: Submitted[PreviewRequest], exc: BaseException) -> None:
        self.ctx.report(None, "Preview", exc)

    def _dropped(self) -> None:
        self.ctx.stats.dropped += 1

    def close(self) -> None:
        self.worker.close()
