"""Timeline panel: a frame slider over the current track (a demo or a replayed
rollout), play / pause, and the playback speed (real time at 1x).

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
        self._step_lock = threading.RLock()  # a pause never lets one more playback step through
        self._clock = 0.0  # playback time, seconds since the track's start
        self._clock_frame = -1
        with gui.add_folder("Timeline"):
            self.source = gui.add_markdown("Nothing loaded.")
            self.time = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.clock = gui.add_markdown("")
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
        self.time.on_update(ctx.guard("Move in time", self._moved))
        self.play.on_click(ctx.guard("Play", self._toggle))
        ctx.on("demo", lambda data: self.show(ctx.scene.track))
        ctx.on("deselected", lambda demo_id: self.show(None))
        self._thread = threading.Thread(target=self._run, name="studio-playback", daemon=True)
        self._thread.start()

    def show(self, track: Track | None) -> None:
        """Put `track` on the timeline (already set on the scene), at its start."""
        self.pause()
        if track is None:
            self.source.content = "Nothing loaded."
            self.time.disabled = self.play.disabled = True
            return
        self.source.content = f"**{track.label}** · {track.num_frames} frames · {track.duration:.1f} s"
        self.time.max = max(track.num_frames - 1, 1)
        self.time.value = 0
        self._moved(None)
        self.time.disabled = self.play.disabled = False

    @property
    def speed_factor(self) -> float:
        return float(self.speed.value.rstrip("x"))

    def pause(self) -> None:
        with self._step_lock:
            self._playing.clear()
        self.play.label, self.play.icon = "Play", viser.Icon.PLAYER_PLAY

    def _moved(self, event: viser.GuiEvent | None) -> None:
        track = self.ctx.scene.track
        if track is not None:
            i = self.ctx.scene.set_frame(int(self.time.value))
            self.clock.content = f"t = {track.timestamps[i] - track.timestamps[0]:.2f} s of {track.duration:.1f} s"

    def _toggle(self, event: viser.GuiEvent) -> None:
        if self._playing.is_set():
            self.pause()
            return
        track = self.ctx.scene.track
        if track is None:
            return
        if self.time.value >= track.num_frames - 1:
            self.time.value = 0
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
            try:
                self._advance(now - last)
            except Exception as exc:  # playback stops; the error is shown, the thread lives on
                self.pause()
                self.ctx.report(None, "Playback", exc)
            last = now

    def _advance(self, dt: float) -> None:
        """One playback step: move the clock by dt x speed and the slider to its frame."""
        track = self.ctx.scene.track
        if track is None:
            self.pause()
            return
        i = min(int(self.time.value), track.num_frames - 1)
        if self._clock_frame != i:  # the user moved the slider: play on from there
            self._clock = float(track.timestamps[i] - track.timestamps[0])
        self._clock += dt * self.speed_factor
        frame = track.frame_at(self._clock)
        self._clock_frame = frame
        with self._step_lock:
            if not self._playing.is_set():
                return
            self.time.value = frame
            if frame >= track.num_frames - 1:
                self.pause()
