"""The studio viewer: a viser server whose scene and panels drive a `StudioService`.

    viewer = launch_viewer(service, port=8080)   # http://127.0.0.1:8080
    ...
    viewer.close()

One viewer serves every browser that connects; they share the scene and the panels
(one robot, one current demo). All state lives in the viewer's `StudioContext`; the
module holds none. `viewer.stats` keeps the s*/S slider's redraw latency.
"""
from __future__ import annotations

import contextlib
import sys
from typing import Any

import viser

from app.studio.latency import RedrawStats
from app.studio.panels.calibration import CalibrationPanel
from app.studio.panels.common import FINAL_STATES, StudioContext
from app.studio.panels.demo import DemoPanel, show_demo
from app.studio.panels.episodes import EpisodesPanel
from app.studio.panels.execute import ExecutePanel
from app.studio.panels.refine import RefinePanel
from app.studio.panels.rollouts import RolloutsPanel
from app.studio.panels.teleop import EstopButton, TeleopPanel
from app.studio.panels.timeline import TimelinePanel
from app.studio.scene import StudioScene
from app.studio.sync import StoreWatcher

#: Hides viser's finished-upload toast (Mantine draws an icon only in that one).
UPLOAD_TOAST_CSS = "<style>.mantine-Notification-root:has(.mantine-Notification-icon){display:none !important}</style>"
#: The demo opened first when it exists: the authors' real "close the laptop" demo.
PREFERRED_DEMO_SOURCE = "release-npy"


class StudioViewer:
    """The running studio UI.

    Args:
        service: a started `server.service.StudioService`.
        server: the viser server to build into.
        api_url: base URL of the REST API, for download links (None: links show the path).
        debounce_s: the s*/S preview's debounce window, seconds.
        poll_s: how often the UI looks for demos and rollouts changed through the API, seconds.
    """

    def __init__(self, service: Any, server: viser.ViserServer, *, api_url: str | None = None,
                 debounce_s: float = 0.06, poll_s: float = 1.0) -> None:
        self.server = server
        server.gui.configure_theme(control_width="large", show_share_button=False, brand_color=(225, 70, 40))
        server.gui.main_panel.dock_right()
        server.gui.set_panel_label("DemoDiffusion Studio")
        server.initial_camera.position = (2.0, -0.45, 1.2)  # in front of the robot, between the capture cameras
        server.initial_camera.look_at = (0.4, 0.0, 0.1)
        # One notification per action: viser's own "File uploaded successfully." toast
        # (the only notification drawn with an icon) would sit beside the studio's
        # verdict on the file (imported, or refused and why); hide it.
        server.gui.add_html(UPLOAD_TOAST_CSS)
        self.scene = StudioScene(server)
        self.ctx = StudioContext(service=service, server=server, scene=self.scene, api_url=api_url)
        gui = server.gui
        # The e-stop heads the panel, above every folder (each robot folder repeats it).
        self.estop = EstopButton(self.ctx, gui, hint="stop every robot now: teleop, rollout or replay")
        self.demo = DemoPanel(self.ctx, gui)
        self.timeline = TimelinePanel(self.ctx, gui)
        self.refine = RefinePanel(self.ctx, gui, debounce_s=debounce_s)
        self.execute = ExecutePanel(self.ctx, gui, self.refine)
        self.rollouts = RolloutsPanel(self.ctx, gui, self.timeline)
        self.calibration = CalibrationPanel(self.ctx, gui)
        self.teleop = TeleopPanel(self.ctx, gui)
        self.episodes = EpisodesPanel(self.ctx, gui, self.timeline)
        self.watcher = StoreWatcher(self.ctx, poll_s=poll_s)
        self.ctx.spawn("Open the studio", self._open_first_demo)

    # ------------------------------------------------------------------ facts

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{self.port}"

    @property
    def stats(self) -> RedrawStats:
        """Slider-to-redraw latency (total, preview, draw) and dropped requests."""
        return self.ctx.stats

    @property
    def errors(self) -> list[str]:
        """Every error shown to the user so far ("what: Type: message")."""
        return list(self.ctx.errors)

    # ------------------------------------------------------------------ driving it from code

    def pick_demo(self, demo_id: str) -> None:
        """Select and draw a demo, as the Demo dropdown does."""
        self.demo.pick(demo_id)

    def set_noise_level(self, k: float) -> None:
        """Move the s*/S slider (its callbacks run, as for a user's move)."""
        self.refine.noise.value = float(k)

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Wait until no preview is pending or being computed."""
        return self.refine.worker.wait_idle(timeout)

    def close(self) -> None:
        """Stop playback, polling and the preview worker, then the viser server."""
        self.ctx.closed.set()
        self.watcher.close()
        self.refine.close()
        with contextlib.redirect_stdout(sys.stderr):  # viser prints "Server stopped"
            self.server.stop()

    stop = close  # the name `demodiffusion studio` calls on shutdown

    # ------------------------------------------------------------------ start-up

    def _open_first_demo(self) -> None:
        """Wait for the example demos (seeded as a job on first start), then show the
        real release demo (else the newest demo)."""
        service = self.ctx.service
        for job in service.list_jobs():
            if job.kind == "seed-examples" and job.state not in FINAL_STATES:
                self.ctx.notify(None, "Preparing the example demos", "the real closelaptop demo and one "
                                "synthetic demo per task; this takes a few seconds", seconds=8.0)
                self.ctx.wait_job(job.id)
        self.demo.refresh()
        self.demo.refresh_rigs()
        self.rollouts.refresh()
        if self.ctx.selection.demo_id is not None:
            return
        demos = service.list_demos()
        if not demos:
            return
        first = next((d for d in demos if d.source == PREFERRED_DEMO_SOURCE), demos[-1])
        self.demo.refresh(select=first.id)
        show_demo(self.ctx, first.id)


def launch_viewer(service: Any, *, host: str = "127.0.0.1", port: int = 8080, api_url: str | None = None,
                  debounce_s: float = 0.06, poll_s: float = 1.0) -> StudioViewer:
    """Start a viser server on host:port and build the studio over `service`.

    Args:
        service: a started `server.service.StudioService`.
        host, port: where viser listens (port 0 picks a free port).
        api_url: base URL of the REST API (e.g. "http://127.0.0.1:8000"), for the
            MCAP download links; None shows the route instead.
        debounce_s: the s*/S preview's debounce window, seconds.
        poll_s: how often the UI looks for changes made through the API, seconds.
    """
    with contextlib.redirect_stdout(sys.stderr):  # viser prints its banner whatever `verbose` says
        server = viser.ViserServer(host=host, port=port, label="DemoDiffusion Studio", verbose=False)
    try:
        return StudioViewer(service, server, api_url=api_url, debounce_s=debounce_s, poll_s=poll_s)
    except BaseException:
        server.stop()
        raise
