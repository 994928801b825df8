"""Execute panel: launch a rollout of the current demo with the Refine panel's method,
s*/S and seed; a progress bar while it runs, the policy camera's view, then the result
(success, steps, time).
"""
from __future__ import annotations

import time

import numpy as np
import viser

from app.studio.panels.common import StudioContext, job_failed
from app.studio.panels.refine import RefinePanel
from app.studio.panels.teleop import EstopButton
from app.studio.track import FINGER_OPEN_M
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.logs.mcap_io import McapLogError
from demodiffusion_core.logs.rollout_log import read_rollout_log
from server.errors import NotFoundError
from server.schemas import RolloutRequest

#: How often the camera view and progress are refreshed while a rollout runs, seconds.
POLL_S = 0.25
#: How often the robot and the executed path are redrawn from the growing log, seconds.
LIVE_S = 1.0


def rollout_result(info) -> str:
    """Markdown of a finished rollout."""
    outcome = {True: "**success**", False: "**failure**", None: "no outcome"}[info.success]
    return (f"{outcome} · {info.steps} steps in {info.seconds:.1f} s ({info.sim_steps_per_s:.0f} steps/s)  \n"
            f"{info.method}, s*/S = {info.noise_level:.2f}, seed {info.seed} · rollout `{info.id}`")


class ExecutePanel:
    """The Execute folder of the GUI."""

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi, refine: RefinePanel) -> None:
        self.ctx = ctx
        self.refine = refine
        with gui.add_folder("Execute"):
            robots = {r["name"]: r for r in ctx.service.robots.status()}
            self._robots = robots
            self.robot = gui.add_dropdown("Robot", tuple(robots), initial_value="sim",
                                          hint="which robot Execute moves (a real one asks for confirmation first)")
            self.moves = gui.add_markdown(_moves_text(robots["sim"]))
            self.estop = EstopButton(ctx, gui, hint="stop every robot now; they refuse new sessions until released")
            self.release = gui.add_button("Release e-stop", icon=viser.Icon.LOCK_OPEN, visible=False)
            self.button = gui.add_button("Execute", color="green", icon=viser.Icon.PLAYER_PLAY)
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.result = gui.add_markdown("Runs the current demo with the Refine settings.")
            self.camera = gui.add_image(_blank(), label="Policy camera", visible=False)
        self.button.on_click(ctx.guard("Execute", self._execute))
        self.robot.on_update(lambda _: setattr(self.moves, "content", _moves_text(self._robots[self.robot.value])))
        ctx.on("estop", lambda *_: setattr(self.release, "visible", True))
        self.release.on_click(ctx.guard("Release e-stop", self._release))

    def _release(self, event: viser.GuiEvent) -> None:
        for name in self._robots:
            self.ctx.service.robots.release_estop(name)
        self.release.visible = False
        self.ctx.notify(event.client, "E-stop released", "the robots accept sessions again", color="green")

    def _confirm_real(self, event: viser.GuiEvent) -> None:
        """A rollout on a real robot: ask first (the robot moves to the demo's start)."""
        spec = self._robots[self.robot.value]
        with event.client.gui.add_modal(f"Move the real robot? ({spec['description']})") as modal:
            event.client.gui.add_markdown("The robot moves slowly to the demo's first configuration, then follows "
                                          "the retargeted demo (kinematic). Check that the workspace is clear and "
                                          "keep a hand on the hardware e-stop.")
            go = event.client.gui.add_button("Move the robot", color="red")
            cancel = event.client.gui.add_button("Cancel")

            def start(e: viser.GuiEvent) -> None:
                modal.close()
                self._execute(e, confirmed=True)

            go.on_click(self.ctx.guard("Execute", start))
            cancel.on_click(lambda _: modal.close())

    def _show_live(self, rollout_id: str) -> None:
        """The robot where the running rollout has it, and the path executed so far
        (read from the log as it is written; a cut-off file reads fine)."""
        try:
            log = read_rollout_log(self.ctx.service.rollout_mcap_path(rollout_id))
        except (NotFoundError, McapLogError):  # no log yet, or not a readable prefix yet
            return
        if len(log.q) == 0:
            return
        self.ctx.scene.show_live(log.q[-1], FINGER_OPEN_M * float(log.gripper_opening[-1]), log.tcp_positions,
                                 1.0 - log.gripper_opening)

    def _execute(self, event: viser.GuiEvent, confirmed: bool = False) -> None:
        demo_id = self.ctx.selection.demo_id
        if demo_id is None:
            raise ValidationError("no demo selected; pick or record a demo first")
        if self._robots[self.robot.value]["real"] and not confirmed:
            self._confirm_real(event)
            return
        method = self.refine.method.value
        request = RolloutRequest(demo_id=demo_id, method=method, noise_level=self.refine.noise_level,
                                 seed=int(self.refine.seed.value), robot=self.robot.value, confirmed=confirmed)
        job, rollout_id = self.ctx.service.start_rollout(request)
        with self.ctx.lock:
            self.ctx.selection.rollout_id = rollout_id
            self.ctx.selection.showing = "rollout"
        self.button.disabled = True
        self.progress.value, self.progress.visible = 0.0, True
        self.result.content = f"rollout `{rollout_id}`: {job.state}…"
        self.ctx.emit("rollouts")
        client = event.client
        self.ctx.spawn("Rollout", lambda: self._follow(job.id, rollout_id, client), client)

    def _follow(self, job_id: str, rollout_id: str, client: viser.ClientHandle | None) -> None:
        last_live = 0.0

        def show(job) -> None:
            nonlocal last_live
            self.progress.value = 100.0 * job.progress
            self.result.content = f"rollout `{rollout_id}`: {job.state} · {job.message}"
            frame = self.ctx.service.rollout_frame(rollout_id)
            if frame is not None:
                self.camera.image, self.camera.visible = frame, True
            if job.state == "running" and time.monotonic() - last_live > LIVE_S:
                last_live = time.monotonic()
                self._show_live(rollout_id)

        try:
            job = self.ctx.wait_job(job_id, show, poll_s=POLL_S)
        finally:
            self.button.disabled = False
            self.progress.visible = False
        if job is None:
            return
        self.ctx.emit("rollouts")
        if job.state != "succeeded":
            self.result.content = f"rollout `{rollout_id}`: {job.state}"
            raise job_failed(job)
        info = self.ctx.service.get_rollout(rollout_id)
        self.result.content = rollout_result(info)
        self.ctx.emit("replay", rollout_id)  # the Rollouts panel puts it on the timeline
        self.ctx.notify(client, "Rollout finished", "success" if info.success else "the task was not completed",
                        color="green" if info.success else "yellow")


def _moves_text(robot: dict) -> str:
    """Markdown: which robot Execute will move."""
    kind = "**real robot**: kinematic retargeting only, asks for confirmation" if robot["real"] else "simulation"
    return f"Execute moves: {robot['description']} ({kind})"


def _blank() -> np.ndarray:
    return np.full((240, 320, 3), 235, dtype=np.uint8)
