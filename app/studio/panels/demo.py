"""Demo panel: pick, import (release .npy / our .npz, or multi-view videos plus a rig),
record (from the cameras of a stored rig when they are connected, else from the
simulated capture rig), delete; its Scene folder places the task's objects
(`panels.scene_placement`).

Picking a demo draws it: the task scene with the demo's layout, the capture rig, the
human hand, the retargeted path; then tells the other panels ("demo" event).
"""
from __future__ import annotations

import io
import zipfile
from pathlib import PurePosixPath

import numpy as np
import viser

from app.studio.panels.common import IdDropdown, StudioContext, job_failed
from app.studio.panels.scene_placement import ScenePanel
from app.studio.track import Track, finger_from_closing
from demodiffusion_core.errors import ValidationError

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm")


def demo_track(data) -> Track:
    """The timeline content of a demo: IK joints, gripper and hand per frame."""
    r = data.robot_demo.retargeted
    return Track(
        label=f"demo {data.info.name}",
        timestamps=r.timestamps,
        q=data.robot_demo.ik.joints.q,
        finger=finger_from_closing(r.gripper_closing),
        tcp=r.tcp_poses[:, :3, 3],
        hand=data.hand.keypoints,
    )


def show_demo(ctx: StudioContext, demo_id: str) -> None:
    """Load a demo from the service and draw it; then emit "demo"."""
    data = ctx.service.demo_data(demo_id)
    scene = ctx.scene
    sim_rig = scene.show_task_scene(data.task, data.layout)
    scene.show_rig(data.rig if data.rig is not None else sim_rig)
    r = data.robot_demo.retargeted
    scene.hide_refined()
    scene.show_paths(r.tcp_poses[:, :3, 3], r.gripper_closing)
    scene.set_track(demo_track(data))
    hand = data.hand.keypoints.reshape(-1, 3)
    scene.frame_points(np.concatenate([r.tcp_poses[:, :3, 3], hand[np.isfinite(hand).all(axis=1)]]))
    with ctx.lock:
        ctx.selection.demo_id = demo_id
        ctx.selection.demo = data
        ctx.selection.preview = None
    ctx.emit("demo", data)


def open_demo(ctx: StudioContext, demo_id: str) -> None:
    """The user picks a demo: draw it with its refined preview (not a replay)."""
    with ctx.lock:
        ctx.selection.showing = "preview"
    show_demo(ctx, demo_id)


def demo_summary(info) -> str:
    """Markdown lines describing a demo record."""
    s = info.summary or {}
    lines = [
        f"**{info.name}** · task `{info.task}` · {info.source}",
        f"{info.frames} frames at {info.rate_hz:g} Hz ({info.duration_s:.1f} s) · prompt: *{info.prompt}*",
    ]
    if s:
        unreachable = len(s.get("unreachable_frames", []))
        degenerate = len(s.get("degenerate_frames", []))
        lines.append(f"unreachable frames: {unreachable} · degenerate frames: {degenerate}"
                     f" · gripper flipped: {s.get('gripper_flipped', False)}")
    for warning in getattr(info, "warnings", None) or ():
        lines.append(f"⚠️ **warning:** {warning}")
    return "  \n".join(lines)


def videos_from_zip(data: bytes) -> dict[str, bytes]:
    """Camera name -> video bytes from a .zip of `<camera>.<mp4|avi|...>` files."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as exc:
        raise ValidationError(f"videos: not a .zip archive ({exc}); expected a .zip of <camera>.mp4 files") from None
    videos = {}
    for entry in archive.infolist():
        path = PurePosixPath(entry.filename)
        if entry.is_dir() or path.suffix.lower() not in VIDEO_SUFFIXES:
            continue
        if path.stem in videos:
            raise ValidationError(f"videos: camera {path.stem!r} appears twice in the archive")
        videos[path.stem] = archive.read(entry)
    if not videos:
        raise ValidationError(f"videos: no video files in the archive; expected <camera>{'|'.join(VIDEO_SUFFIXES)}")
    return videos


class DemoPanel:
    """The Demo folder of the GUI."""

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi) -> None:
        self.ctx = ctx
        tasks = [t.name for t in ctx.service.tasks()]
        with gui.add_folder("Demo"):
            self.picker = IdDropdown(gui, "Demo", "(pick a demo)", hint="the demonstration to inspect and execute",
                                     pick_first=False)
            self.info = gui.add_markdown("Pick a demo, or record one below.")
            self.delete = gui.add_button("Delete demo", color="red", icon=viser.Icon.TRASH,
                                         hint="removes the demo; its rollouts keep their logs")
            #: where the task's objects stand for this demo (a gizmo, the fit to the hand's path)
            self.scene = ScenePanel(ctx, gui)
            with gui.add_folder("Record (simulated capture rig)", expand_by_default=True):
                gui.add_markdown("A synthetic human performs the task in front of the simulation's "
                                 "four capture cameras; its hand is estimated per view and triangulated.")
                self.record_task = gui.add_dropdown("Task", tasks, initial_value=tasks[0])
                self.record_seed = gui.add_number("Seed", 1, min=0, max=2**31 - 1, step=1,
                                                 hint="the example demos use seed 0")
                self.record = gui.add_button("Record demo", icon=viser.Icon.VIDEO)
                self.record_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            with gui.add_folder("Record (connected cameras)", expand_by_default=False):
                gui.add_markdown("The cameras of a stored rig (OpenCV / RealSense), then MediaPipe per "
                                 "view and triangulation. Without cameras, use the simulated rig above.")
                self.camera_rig = IdDropdown(gui, "Rig", "(no rigs stored)")
                self.camera_seconds = gui.add_number("Seconds", 10.0, min=1.0, max=120.0, step=1.0)
                self.record_cameras = gui.add_button("Record from cameras", icon=viser.Icon.CAMERA)
            with gui.add_folder("Import", expand_by_default=False):
                self.import_task = gui.add_dropdown("Task of the upload", tasks, initial_value=tasks[0])
                self.force = gui.add_checkbox("Store if suspicious", False,
                                              hint="keep a demo that looks wrong but possible (e.g. out of the robot's "
                                                   "reach), with its warning; impossible input is always refused")
                self.upload = gui.add_upload_button("Upload .npy / .npz", icon=viser.Icon.UPLOAD,
                                                    hint="the authors' release (T, 21, 3) .npy, or our .npz")
                self.video_rig = IdDropdown(gui, "Rig of the videos", "(no rigs stored)")
                self.upload_videos = gui.add_upload_button("Upload videos (.zip)", icon=viser.Icon.UPLOAD,
                                                           hint="a .zip of <camera>.mp4, one per rig camera")
        self.picker.on_pick(ctx.guard("Open demo", lambda event, demo_id: open_demo(ctx, demo_id)))
        self.delete.on_click(ctx.guard("Delete demo", self._delete))
        self.record.on_click(ctx.guard("Record demo", self._record))
        self.record_cameras.on_click(ctx.guard("Record from cameras", self._record_from_cameras))
        self.upload.on_upload(ctx.guard("Import demo", self._import))
        self.upload_videos.on_upload(ctx.guard("Import videos", self._import_videos))
        ctx.on("demos", self.refresh)
        ctx.on("rigs", self.refresh_rigs)
        ctx.on("demo", lambda data: setattr(self.info, "content", demo_summary(data.info)))
        ctx.on("deselected", self._deselected)

    # ------------------------------------------------------------------ actions

    def refresh(self, select: str | None = None) -> None:
        demos = self.ctx.service.list_demos()
        self.picker.refresh([(d.id, f"{d.name} · {d.task} ({d.id[-4:]})") for d in demos], select)

    def refresh_rigs(self) -> None:
        rigs = [(r.id, f"{r.name} ({len(r.cameras)} cameras)") for r in self.ctx.service.list_rigs()]
        self.video_rig.refresh(rigs)
        self.camera_rig.refresh(rigs)

    def pick(self, demo_id: str) -> None:
        """Select and draw a demo (as if picked in the dropdown)."""
        self.refresh(select=demo_id)
        open_demo(self.ctx, demo_id)

    def _delete(self, event: viser.GuiEvent) -> None:
        demo_id = self.picker.selected_id
        if demo_id is None:
            raise ValidationError("no demo selected; pick one to delete")
        self.ctx.service.delete_demo(demo_id)
        self.ctx.notify(event.client, "Demo deleted", f"{demo_id} (its rollouts keep their logs)")
        with self.ctx.lock:
            if self.ctx.selection.demo_id == demo_id:
                self.ctx.selection.demo_id = self.ctx.selection.demo = None
        self.refresh()
        if self.picker.selected_id is None and self.picker.ids:
            self.picker.select(self.picker.ids[-1])  # move on to the newest demo left

    def _deselected(self, demo_id: str) -> None:
        """The demo on screen was deleted elsewhere: clear the scene, say so."""
        self.ctx.scene.clear_demo()
        self.info.content = (f"**No demo selected**: demo `{demo_id}` was deleted (through the API or another window). "
                             "Pick another demo.")

    def _record(self, event: viser.GuiEvent) -> None:
        task, seed = self.record_task.value, int(self.record_seed.value)
        job = self.ctx.service.create_simulated_demo(task, seed)
        self._follow_recording(job.id, event.client, self.record, f"{task}, seed {seed}")

    def _record_from_cameras(self, event: viser.GuiEvent) -> None:
        rig_id = self.camera_rig.selected_id
        if rig_id is None:
            raise ValidationError("no rig stored; add one in the Calibration panel (upload or calibrate)")
        task = self.record_task.value
        job = self.ctx.service.record_demo_from_cameras(rig_id, float(self.camera_seconds.value), task)
        self._follow_recording(job.id, event.client, self.record_cameras, f"{task}, from cameras")

    def _follow_recording(self, job_id: str, client: viser.ClientHandle | None, button: viser.GuiButtonHandle,
                          what: str) -> None:
        """Show the recording job's progress; open the demo it makes."""
        button.disabled = True
        self.record_progress.visible = True

        def wait() -> None:
            try:
                done = self.ctx.wait_job(job_id, lambda j: setattr(self.record_progress, "value", 100 * j.progress))
            finally:
                button.disabled = False
                self.record_progress.visible = False
            if done is None:
                return
            if done.state != "succeeded":
                raise job_failed(done)
            self.ctx.notify(client, "Demo recorded", what)
            self.pick(done.result["demo_id"])

        self.ctx.spawn("Record demo", wait, client)

    def _import(self, event: viser.GuiEvent) -> None:
        upload = self.upload.value
        info = self.ctx.service.import_demo(upload.content, upload.name, self.import_task.value,
                                            force=bool(self.force.value))
        self.ctx.notify(event.client, "Demo imported", f"{upload.name}: {info.frames} frames")
        self.pick(info.id)

    def _import_videos(self, event: viser.GuiEvent) -> None:
        rig_id = self.video_rig.selected_id
        if rig_id is None:
            raise ValidationError("no rig selected: add or calibrate a rig (Calibration panel) first")
        videos = videos_from_zip(self.upload_videos.value.content)
        job = self.ctx.service.import_demo_from_videos(videos, rig_id, self.import_task.value,
                                                       force=bool(self.force.value))
        client = event.client

        def wait() -> None:
            done = self.ctx.wait_job(job.id)
            if done is None:
                return
            if done.state != "succeeded":
                raise job_failed(done)
            self.pick(done.result["demo_id"])

        self.ctx.spawn("Process videos", wait, client)

