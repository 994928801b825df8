"""Teleop panel: drive the robot from a transform gizmo on the TCP, or from a tracked hand.

- *Start* takes the robot (a session of `server.teleop`; the robot is refused while a
  rollout or another session holds it) in the chosen mode, with DemoDiffusion assist
  at k when *Assist* is on (the live retargeted chunk is refined before it is sent;
  the state line shows what the IK + refinement costs per tick).
- Gizmo mode: the robot follows the gizmo **while it is held** (dragged): that is the
  clutch. *Latch clutch* keeps it following after the mouse is released. While the
  clutch is held the panel sends the gizmo's pose 15 times a second; when it is let
  go, or the browser that held it disconnects, the targets stop and the dead-man stop
  halts the robot 0.5 s later (releasing stops it at once).
- Hand mode: the live hand sets the target (on the simulator: the simulated capture
  rig watching a synthetic operator); *Clutch* must be on for the robot to move. The
  live triangulated hand skeleton is drawn in the 3D scene at the control rate (each
  new capture), and removed when the session ends.
- *Gripper*: open / close (gizmo mode; the hand's own opening in hand mode).
- The session state (idle / refused and why / ramping / engaged / dead-man /
  e-stopped) is always shown, with the latency and steps.
- **E-STOP** (`EstopButton`, in this and every studio folder): `robots.estop`, the
  same call as `POST /api/robot/stop`: every robot stops at once, teleop, rollout or
  replay, and stays latched until released.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np
import viser

from app.studio.panels.common import StudioContext
from app.studio.track import FINGER_OPEN_M
from demodiffusion_core.errors import ValidationError
from server.teleop import TeleopRequest, TeleopTarget

#: Targets per second while the clutch is held (the control rate).
SEND_HZ = 15.0
#: The robot and the state line are redrawn every this many sends (7.5 Hz: every
#: redraw costs each browser a WebGL frame, seconds of CPU with software rendering).
DRAW_EVERY = 2
#: Executed TCP points drawn behind the robot.
TRAIL = 300


def _wxyz(rotation: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return float(w), float(x), float(y), float(z)


def _matrix(position: Any, wxyz: Any) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    w, x, y, z = (float(v) for v in wxyz)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    T[:3, 3] = np.asarray(position, dtype=np.float64)
    return T


def state_markdown(info: Any) -> str:
    """The session state line (markdown)."""
    if info is None:
        return "**no session** · press *Start* to take the robot"
    head = f"**{info.state}** · {info.message}"
    facts = [f"{info.mode} on {info.robot}", f"{info.steps} steps"]
    if info.latency_ms_p50 is not None:
        facts.append(f"input to command {info.latency_ms_p50:.0f} ms")
    if info.plan_ms_mean is not None:
        facts.append(f"IK{' + refine' if info.noise_level > 0 else ''} {info.plan_ms_mean:.1f} ms/tick")
    if info.hand_frames is not None:
        facts.append(f"hand {info.hand_tracked}/{info.hand_frames} frames")
    return f"{head}  \n{' · '.join(facts)} · episode `{info.episode_id}`"


class EstopButton:
    """A red E-STOP button: `service.robots.estop` (the e-stop of `POST /api/robot/stop`)."""

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi, hint: str = "stop every robot now") -> None:
        self.ctx = ctx
        self.button = gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP, hint=hint)
        self.button.on_click(ctx.guard("E-stop", lambda event: self.press(event.client)))

    def press(self, client: viser.ClientHandle | None = None) -> dict:
        stopped = self.ctx.service.robots.estop("e-stop pressed in the studio")
        self.ctx.notify(client, "E-STOP", f"stopped: {', '.join(stopped['stopped']) or 'nothing was moving'}; every "
                        "robot is latched until released (Teleop panel: Release e-stop)", color="red", seconds=10.0)
        self.ctx.emit("estop")
        return stopped


class TeleopPanel:
    """The Teleop folder of the GUI."""

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi) -> None:
        self.ctx = ctx
        self.session_id: str | None = None
        self._held = threading.Event()  # the gizmo is being dragged (or latched)
        self._holder: int | None = None  # the client holding it
        self._lock = threading.Lock()
        self._trail: deque[np.ndarray] = deque(maxlen=TRAIL)
        self._gripper = 0.0
        self._hand_time: float | None = None  # capture time of the hand drawn now
        tasks = tuple(t.name for t in ctx.service.tasks())
        with gui.add_folder("Teleop"):
            self.estop = EstopButton(ctx, gui)
            self.state = gui.add_markdown(state_markdown(None))
            self.mode = gui.add_dropdown("Mode", ("gizmo", "hand"), initial_value="gizmo",
                                         hint="gizmo: drag the TCP gizmo; hand: a live tracked hand")
            self.task = gui.add_dropdown("Task", tasks, initial_value=tasks[0])
            self.assist = gui.add_checkbox("DemoDiffusion assist", False,
                                           hint="refine the live retargeted chunk with the policy before sending it")
            self.noise = gui.add_slider("Assist k", 0.0, 1.0, 0.05, 0.2, hint="noise level k = s*/S of the refinement")
            self.start = gui.add_button("Start", color="green", icon=viser.Icon.PLAYER_PLAY)
            self.stop = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP, disabled=True)
            self.latch = gui.add_checkbox("Latch clutch", False, hint="keep following the gizmo after releasing it")
            self.clutch = gui.add_checkbox("Clutch (hand mode)", False, hint="the robot follows the hand while on")
            self.gripper = gui.add_button_group("Gripper", ("open", "close"))
            self.release = gui.add_button("Release e-stop", icon=viser.Icon.LOCK_OPEN,
                                          hint="an explicit act: the robot may move again")
        self.gizmo = ctx.server.scene.add_transform_controls("/teleop/target", scale=0.18, visible=False)
        self.start.on_click(ctx.guard("Start teleop", self._start))
        self.stop.on_click(ctx.guard("Stop teleop", lambda event: self.end()))
        self.gripper.on_click(ctx.guard("Gripper", self._set_gripper))
        self.clutch.on_update(ctx.guard("Clutch", self._clutch_changed))
        self.latch.on_update(ctx.guard("Latch clutch", self._latch_changed))
        self.release.on_click(ctx.guard("Release e-stop", self._release_estop))
        self.gizmo.on_update(ctx.guard("Gizmo", self._dragged))
        ctx.server.on_client_disconnect(self._disconnected)
        ctx.spawn("Teleop", self._run)

    # ------------------------------------------------------------------ actions

    def _start(self, event: viser.GuiEvent) -> None:
        if self.session_id is not None and self.ctx.service.teleop.get(self.session_id).active:
            raise ValidationError("a teleop session is already running; stop it first")
        k = float(self.noise.value) if self.assist.value else 0.0
        created = self.ctx.service.teleop.start(TeleopRequest(mode=self.mode.value, robot="sim",
                                                              task=self.task.value, noise_level=k))
        self.start_session(created.session_id)

    def start_session(self, session_id: str) -> None:
        """Show and drive a session (started here or through the API)."""
        from demodiffusion_core.sim.task import layout_to_dict
        from demodiffusion_core.sim.tasks import make_task

        info = self.ctx.service.teleop.get(session_id)
        self.session_id = session_id
        self._trail.clear()
        self._gripper = 0.0
        task = make_task(info.task)
        self.ctx.scene.show_task_scene(info.task, layout_to_dict(task.nominal_layout()))
        pose = np.asarray(info.tcp_pose)
        self.gizmo.position, self.gizmo.wxyz = tuple(pose[:3, 3]), _wxyz(pose[:3, :3])
        self.gizmo.visible = True
        self.stop.disabled, self.start.disabled = False, True
        self.state.content = state_markdown(info)

    def end(self) -> None:
        """Stop the session (its episode is kept)."""
        self._held.clear()
        if self.session_id is None:
            return
        info = self.ctx.service.teleop.stop(self.session_id)
        self.state.content = state_markdown(info)
        self._ended()
        self.ctx.emit("episodes")

    def _ended(self) -> None:
        self._held.clear()
        self.ctx.scene.show_teleop_hand(None)
        self._hand_time = None
        self.latch.value = False
        self.clutch.value = False
        self.stop.disabled, self.start.disabled = True, False

    def _set_gripper(self, event: viser.GuiEvent) -> None:
        self._gripper = 1.0 if self.gripper.value == "close" else 0.0

    def _clutch_changed(self, event: viser.GuiEvent) -> None:
        if self.session_id is not None and self.mode_of_session() == "hand":
            self.ctx.service.teleop.clutch(self.session_id, bool(self.clutch.value))

    def _latch_changed(self, event: viser.GuiEvent) -> None:
        if self.latch.value:
            self.hold(event.client)
        else:
            self.let_go()

    def _release_estop(self, event: viser.GuiEvent) -> None:
        self.ctx.service.robots.release_estop("sim")
        self.ctx.notify(event.client, "E-stop released", "the robot may move again", color="yellow")

    def _dragged(self, event: Any) -> None:
        """The gizmo's drag phases: held from "start" (or any "update") to "end"."""
        if event.phase == "end":
            if not self.latch.value:
                self.let_go()
        elif not self._held.is_set():
            self.hold(event.client)

    def _disconnected(self, client: viser.ClientHandle) -> None:
        if self._holder is not None and client.client_id == self._holder:  # the tab closed mid-drag
            self.let_go()

    def hold(self, client: viser.ClientHandle | None = None) -> None:
        """The operator holds the clutch: the gizmo's pose is sent at 15 Hz."""
        with self._lock:
            self._holder = None if client is None else client.client_id
        self._held.set()

    def let_go(self) -> None:
        """Clutch released: the robot holds still at once."""
        self._held.clear()
        if self.session_id is not None and self.mode_of_session() == "gizmo":
            try:
                self.ctx.service.teleop.release(self.session_id)
            except Exception:  # the session already ended
                pass

    def mode_of_session(self) -> str | None:
        if self.session_id is None:
            return None
        return self.ctx.service.teleop.get(self.session_id).mode

    # ------------------------------------------------------------------ the loop

    def _run(self) -> None:
        """Send the gizmo while held, redraw the robot and the state, 15 times a second."""
        period = 1.0 / SEND_HZ
        tick = 0
        while not self.ctx.closed.wait(period):
            tick += 1
            sid = self.session_id
            if sid is None:
                continue
            try:
                info = self.ctx.service.teleop.get(sid)
            except Exception:  # noqa: BLE001 - dropped sessions: show nothing
                continue
            if info.active and info.mode == "gizmo" and self._held.is_set():
                pose = _matrix(self.gizmo.position, self.gizmo.wxyz)
                try:
                    info = self.ctx.service.teleop.target(sid, TeleopTarget(tcp_pose=pose.tolist(), gripper=self._gripper))
                except ValidationError as exc:
                    self.state.content = f"**target refused** · {exc}"
                    continue
            if info.mode == "hand" and info.active:
                self._draw_hand(info)
            if tick % DRAW_EVERY == 0 or not info.active:
                self._draw(info)
            if not info.active:
                self._ended()
                self.session_id = None
                self.ctx.emit("episodes")

    def _draw_hand(self, info: Any) -> None:
        """The live hand skeleton, when a new capture was tracked (at most the loop's rate)."""
        if info.hand_keypoints is None or info.hand_time == self._hand_time:
            return
        self._hand_time = info.hand_time
        self.ctx.scene.show_teleop_hand(np.array([[np.nan] * 3 if p is None else p for p in info.hand_keypoints]))

    def _draw(self, info: Any) -> None:
        tcp = np.asarray(info.tcp_pose)
        self._trail.append(tcp[:3, 3])
        trail = np.asarray(self._trail)
        self.ctx.scene.show_live(np.asarray(info.q), FINGER_OPEN_M * info.gripper_opening, trail, np.zeros(len(trail)))
        if info.mode == "hand" and info.target is not None:  # the gizmo shows the hand's target
            target = np.asarray(info.target)
            self.gizmo.position, self.gizmo.wxyz = tuple(target[:3, 3]), _wxyz(target[:3, :3])
        self.state.content = state_markdown(info)
        self.last_drawn = time.monotonic()
