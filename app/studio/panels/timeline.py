"""Timeline panel: a time slider over the current track (a demo or a replayed
rollout), play / pause, and the playback speed.

Playback runs on one daemon thread per viewer that moves the slider; moving the
slider (by hand or by playback) poses the scene at that time.
"""
from __future__ import annotations

import threading
import time

import viser

from app.studio.panels.common import StudioContext
from app.studio.track import Track

SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")


class TimelinePanel:
    """The Timeline folder of the GUI."""

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi) -> None:
        self.ctx = ctx
        self._playing = threading.Event()
        with gui.add_folder("Timeline"):
            self.source = gui.add_markdown("Nothing loaded.")
            self.time = gui.add_slider("Time (s)", min=0.0, max=1.0, step=1 / 15, initial_value=0.0, disabled=True)
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
        self.time.on_update(ctx.guard("Move in time", self._moved))
        self.play.on_click(ctx.guard("Play", self._toggle))
        ctx.on("demo", lambda data: self.show(ctx.scene.track))
        self._thread = threading.Thread(target=self._run, name="studio-playback", daemon=True)
        self._thread.start()

    def show(self, track: Track | None) -> None:
        """Put `track` on the timeline (already set on the scene), at its start."""
        self.pause()
        if track is None:
            self.source.content = "Nothing loaded."
            self.time.disabled = self.play.disabled = True
            return
        step = float(track.timestamps[1] - track.timestamps[0]) if track.num_frames > 1 else 1.0
        self.source.content = f"**{track.label}** · {track.num_frames} frames · {track.duration:.1f} s"
        self.time.step = step
        self.time.max = max(track.duration, step)
        self.time.value = 0.0
        self.time.disabled = self.play.disabled = False

    @property
    def speed_factor(self) -> float:
        return float(self.speed.value.rstrip("x"))

    def pause(self) -> None:
        self._playing.clear()
        self.play.label, self.play.icon = "Play", viser.Icon.PLAYER_PLAY

    def _moved(self, event: viser.GuiEvent) -> None:
        track = self.ctx.scene.track
        if track is not None:
            self.ctx.scene.set_frame(track.frame_at(float(self.time.value)))

    def _toggle(self, event: viser.GuiEvent) -> None:
        if self._playing.is_set():
            self.pause()
            return
        track = self.ctx.scene.track
        if track is None:
            return
        if self.time.value >= track.duration:
            self.time.value = 0.0
        self._playing.set()
        self.play.label, self.play.icon = "Pause", viser.Icon.PLAYER_PAUSE

    def _run(self) -> None:
        last = time.perf_counter()
        while not self.ctx.closed.is_set():
            if not self._playing.wait(0.2):
                last = time.perf_counter()
                continue
            self.ctx.closed.wait(1 / 30)
            now = time.perf_counter()
            track = self.ctx.scene.track
            if track is None:
                self.pause()
                continue
            t = min(float(self.time.value) + (now - last) * self.speed_factor, track.duration)
            last = now
            try:
                self.time.value = t
            except Exception as exc:
                self.pause()
                self.ctx.report(None, "Playback", exc)
            if t >= track.duration:
                self.pause()
