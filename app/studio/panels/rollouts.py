"""Rollouts panel: the history, replay of a rollout from its MCAP log on the timeline,
and a download link to the log (the REST route `/api/rollouts/{id}/mcap`).

Replaying draws the executed TCP path solid (with the gripper-closed stretches
marked) over the demo's retargeted path dotted, and puts the logged joints and the
demo hand on the timeline.
"""
from __future__ import annotations

import numpy as np
import viser

from app.studio.panels.common import IdDropdown, StudioContext
from app.studio.panels.demo import show_demo
from app.studio.panels.timeline import TimelinePanel
from app.studio.track import FINGER_OPEN_M, Track
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.logs.rollout_log import RolloutLog, read_rollout_log
from server.errors import NotFoundError


#: A rollout's result marker: what happened to the task (not to the job that ran it).
OUTCOME_MARKERS = {"success": "✅ task done", "failure": "❌ task not done", "interrupted": "⏹ interrupted",
                   "cancelled": "⏹ cancelled", "failed": "⚠️ error"}


def task_outcome(info) -> str:
    """How the task ended, in words with a marker; the run's state while it is not over."""
    outcome = getattr(info, "outcome", None)
    if outcome is None and info.success is not None:  # records written before `outcome` existed
        outcome = "success" if info.success else "failure"
    if outcome is None and info.state in ("failed", "cancelled"):
        outcome = info.state
    return OUTCOME_MARKERS.get(outcome, f"{info.state}…")


def rollout_label(info) -> str:
    return f"{info.created_at[11:19]} {info.method} k={info.noise_level:.2f} · {task_outcome(info)} ({info.id[-4:]})"


def rollout_track(log: RolloutLog, label: str) -> Track:
    """The timeline content of a logged rollout: measured joints and gripper per
    control step, and the demo hand (frame i of the demo shown at step i)."""
    if len(log.times) == 0:
        raise ValidationError(f"{log.path}: the log has no joint states to replay")
    hand = None
    if log.hand_keypoints is not None and len(log.hand_keypoints):
        idx = np.minimum(np.arange(len(log.times)), len(log.hand_keypoints) - 1)
        hand = log.hand_keypoints[idx]
    objects = {body: poses for body, poses in log.object_poses.items() if len(poses) == len(log.times)}
    return Track(label=label, timestamps=log.times, q=log.q, finger=FINGER_OPEN_M * log.gripper_opening,
                 tcp=log.tcp_positions, hand=hand, objects=objects or None)


class RolloutsPanel:
    """The Rollouts folder of the GUI."""

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi, timeline: TimelinePanel) -> None:
        self.ctx = ctx
        self.timeline = timeline
        with gui.add_folder("Rollouts"):
            self.picker = IdDropdown(gui, "Rollout", "(no rollouts yet)")
            self.info = gui.add_markdown("")
            self.replay = gui.add_button("Replay on the timeline", icon=viser.Icon.PLAYER_TRACK_NEXT)
        self.picker.on_pick(ctx.guard("Show rollout", lambda event, rid: self._describe(rid)))
        self.replay.on_click(ctx.guard("Replay rollout", lambda event: self.replay_selected()))
        ctx.on("rollouts", self.refresh)
        ctx.on("replay", self.replay_rollout)

    def refresh(self) -> None:
        rollouts = self.ctx.service.list_rollouts()
        rollouts.sort(key=lambda r: r.created_at, reverse=True)
        self.picker.refresh([(r.id, rollout_label(r)) for r in rollouts],
                            self.picker.selected_id or self.ctx.selection.rollout_id)
        if self.picker.selected_id is not None:
            self._describe(self.picker.selected_id)

    def download_url(self, rollout_id: str) -> str:
        path = f"/api/rollouts/{rollout_id}/mcap"
        return f"{self.ctx.api_url.rstrip('/')}{path}" if self.ctx.api_url else path

    def _describe(self, rollout_id: str) -> None:
        info = self.ctx.service.get_rollout(rollout_id)
        url = self.download_url(rollout_id)
        link = f"[download the MCAP log]({url})" if self.ctx.api_url else f"MCAP log: `GET {url}` on the API server"
        self.info.content = (f"**{task_outcome(info)}** · `{info.id}` on demo `{info.demo_id}`  \n"
                             f"{info.method}, s*/S = {info.noise_level:.2f}, seed {info.seed} · "
                             f"{info.steps} steps, {info.seconds:.1f} s · {info.mcap_bytes / 1e6:.1f} MB  \n{link}")

    def replay_selected(self) -> Track:
        """Load the selected rollout's log and put it on the timeline."""
        rollout_id = self.picker.selected_id
        if rollout_id is None:
            raise ValidationError("no rollout selected; execute one first")
        return self.replay_rollout(rollout_id)

    def replay_rollout(self, rollout_id: str) -> Track:
        """Replay in the rollout's own demo scene (when that demo still exists)."""
        info = self.ctx.service.get_rollout(rollout_id)
        log = read_rollout_log(self.ctx.service.rollout_mcap_path(rollout_id))
        with self.ctx.lock:
            self.ctx.selection.showing = "rollout"  # first: the demo opened below must not redraw its preview over it
        if info.demo_id != self.ctx.selection.demo_id:
            try:
                show_demo(self.ctx, info.demo_id)
            except NotFoundError:
                self.ctx.notify(None, "Demo deleted", f"rollout {rollout_id}'s demo {info.demo_id} is gone; "
                                "replaying in the current scene", color="yellow")
        track = rollout_track(log, f"rollout {rollout_id}")
        scene = self.ctx.scene
        closing = 1.0 - np.clip(log.gripper_opening, 0.0, 1.0)
        demo_path = log.demo_tcp_path if len(log.demo_tcp_path) else log.tcp_positions
        scene.show_paths(demo_path, np.zeros(len(demo_path)), log.tcp_positions, closing, executed=True)
        scene.set_track(track)
        with self.ctx.lock:
            self.ctx.selection.rollout_id = rollout_id
        self.ctx.emit("drawn", f"drawn: **executed path** of rollout `{rollout_id}` ({info.method}, "
                               f"k = {info.noise_level:.2f}, seed {info.seed}) · {task_outcome(info)}")
        self.timeline.show(track)
        return track
