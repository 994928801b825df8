"""Episodes panel: the teleop sessions recorded as episodes (`server.episodes`).

Pick an episode to see its state, steps, the simulator's verdict and the operator's
label; *Success* / *Failure* label it (only successes go into the training set,
`recordings/episodes/manifest.json`), *Trim* drops steps at each end (the recording
stays whole), *Delete* removes it, *Replay* plays its MCAP log on the timeline, and a
link downloads the log (`GET /api/episodes/{id}/mcap`; it opens in Foxglove).
"""
from __future__ import annotations

import viser

from app.studio.panels.common import IdDropdown, StudioContext
from app.studio.panels.rollouts import rollout_track
from app.studio.panels.teleop import EstopButton
from app.studio.panels.timeline import TimelinePanel
from app.studio.track import Track
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.logs.rollout_log import read_rollout_log
from server.episodes import EpisodePatch, EpisodeTrim


def episode_label(info) -> str:  # noqa: ANN001 - an EpisodeInfo
    verdict = info.label or ("recording" if info.state == "recording" else "unlabelled")
    return f"{info.created_at[11:19]} {info.mode} {info.task} · {verdict} ({info.id[-4:]})"


class EpisodesPanel:
    """The Episodes folder of the GUI."""

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi, timeline: TimelinePanel) -> None:
        self.ctx = ctx
        self.timeline = timeline
        with gui.add_folder("Episodes"):
            EstopButton(ctx, gui)
            self.picker = IdDropdown(gui, "Episode", "(no teleop episodes yet)")
            self.info = gui.add_markdown("")
            self.verdict = gui.add_button_group("Label", ("success", "failure"))
            self.trim_start = gui.add_number("Trim start (steps)", 0, min=0, step=1)
            self.trim_end = gui.add_number("Trim end (steps)", 0, min=0, step=1)
            self.apply_trim = gui.add_button("Apply trim", icon=viser.Icon.CUT)
            self.replay = gui.add_button("Replay on the timeline", icon=viser.Icon.PLAYER_TRACK_NEXT)
            self.delete = gui.add_button("Delete episode", color="red", icon=viser.Icon.TRASH)
        self.picker.on_pick(ctx.guard("Show episode", lambda event, eid: self._describe(eid)))
        self.verdict.on_click(ctx.guard("Label episode", lambda event: self.label(self.verdict.value)))
        self.apply_trim.on_click(ctx.guard("Trim episode", lambda event: self.trim(int(self.trim_start.value),
                                                                                   int(self.trim_end.value))))
        self.replay.on_click(ctx.guard("Replay episode", lambda event: self.replay_selected()))
        self.delete.on_click(ctx.guard("Delete episode", lambda event: self.delete_selected()))
        ctx.on("episodes", self.refresh)
        self.refresh()

    def _selected(self) -> str:
        eid = self.picker.selected_id
        if eid is None:
            raise ValidationError("no episode selected; record one in the Teleop panel first")
        return eid

    def refresh(self, select: str | None = None) -> None:
        episodes = self.ctx.service.episodes.list()
        keep = select or self.picker.selected_id or (episodes[0].id if episodes else None)
        self.picker.refresh([(e.id, episode_label(e)) for e in episodes], keep)
        if self.picker.selected_id is not None:
            self._describe(self.picker.selected_id)
        else:
            self.info.content = "Teleop sessions are recorded here as episodes."

    def download_url(self, episode_id: str) -> str:
        path = f"/api/episodes/{episode_id}/mcap"
        return f"{self.ctx.api_url.rstrip('/')}{path}" if self.ctx.api_url else path

    def _describe(self, episode_id: str) -> None:
        e = self.ctx.service.episodes.get(episode_id)
        sim = {True: "task check: success", False: "task check: not done", None: "no task check"}[e.sim_success]
        url = self.download_url(episode_id)
        link = f"[download the MCAP log]({url})" if self.ctx.api_url else f"MCAP log: `GET {url}` on the API server"
        self.info.content = (f"`{e.id}` · {e.state} · {e.mode} on {e.robot}, {e.task}"
                             f"{f', assist k = {e.noise_level:g}' if e.noise_level else ''}  \n"
                             f"{e.steps} steps, {e.seconds:.1f} s · {sim} · label: **{e.label or 'none'}** · "
                             f"trim {e.trim.start}/{e.trim.end} · {'in' if e.in_dataset else 'not in'} the training set"
                             f"{f' · {e.error}' if e.error else ''}  \n{link}")
        self.trim_start.value, self.trim_end.value = e.trim.start, e.trim.end

    def label(self, verdict: str) -> None:
        eid = self._selected()
        self.ctx.service.episodes.patch(eid, EpisodePatch(label=verdict))
        self.refresh(eid)

    def trim(self, start: int, end: int) -> None:
        eid = self._selected()
        self.ctx.service.episodes.patch(eid, EpisodePatch(trim=EpisodeTrim(start=start, end=end)))
        self.refresh(eid)

    def delete_selected(self) -> None:
        eid = self._selected()
        self.ctx.service.episodes.delete(eid)
        self.refresh()

    def replay_selected(self) -> Track:
        """Put the selected episode's logged joints on the timeline."""
        eid = self._selected()
        log = read_rollout_log(self.ctx.service.episodes.mcap_path(eid))
        track = rollout_track(log, f"episode {eid}")
        self.ctx.scene.show_paths(log.tcp_positions, 1.0 - log.gripper_opening, log.tcp_positions,
                                  1.0 - log.gripper_opening)
        self.ctx.scene.set_track(track)
        self.timeline.show(track)
        return track
