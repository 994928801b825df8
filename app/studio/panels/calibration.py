"""Calibration panel: the rig in use (drawn as frustums), its report, adding a
calibrated rig JSON, and calibrating a rig from ChArUco board images.

"Rig in use" is the current demo's rig; demos recorded in simulation use the
simulation's capture cameras (exact ground truth), listed as "simulated capture rig".
Board images come as one .zip with a folder per camera (`<camera>/<image>.png`).
"""
from __future__ import annotations

import io
import json
import zipfile
from pathlib import PurePosixPath

import viser

from app.studio.panels.common import IdDropdown, StudioContext, job_failed
from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.errors import ValidationError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
SIM_RIG = "sim"
ARUCO_DICTIONARIES = ("DICT_5X5_100", "DICT_4X4_50", "DICT_6X6_250", "DICT_APRILTAG_36h11")


def board_images_from_zip(data: bytes) -> dict[str, list[bytes]]:
    """Camera name -> image bytes (sorted by file name) from a .zip of
    `<camera>/<image>` files."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as exc:
        raise ValidationError(f"board images: not a .zip archive ({exc}); expected <camera>/<image>.png files") from None
    images: dict[str, list[tuple[str, bytes]]] = {}
    for entry in archive.infolist():
        path = PurePosixPath(entry.filename)
        if entry.is_dir() or path.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        if len(path.parts) < 2:
            raise ValidationError(f"board images: {entry.filename} is not in a camera folder; "
                                  "expected <camera>/<image>.png")
        images.setdefault(path.parts[-2], []).append((path.name, archive.read(entry)))
    if not images:
        raise ValidationError("board images: no images in the archive; expected <camera>/<image>.png files")
    return {camera: [data for _, data in sorted(files)] for camera, files in images.items()}


def rig_report(rig: CameraRig, report: dict | None) -> str:
    """Markdown: the cameras (size, focal length, position) and the calibration report."""
    lines = [f"{len(rig.cameras)} cameras in frame `{rig.world}`:"]
    for cam in rig.cameras:
        x, y, z = cam.T_world_cam[:3, 3]
        lines.append(f"- `{cam.name}` {cam.width}x{cam.height}, f = {cam.K[0, 0]:.0f} px, at ({x:.2f}, {y:.2f}, {z:.2f}) m")
    if report:
        lines.append("")
        lines.append("Report: " + ", ".join(f"{k} = {json.dumps(v)[:60]}" for k, v in report.items()))
    else:
        lines.append("")
        lines.append("No calibration report stored with this rig.")
    return "\n".join(lines)


class CalibrationPanel:
    """The Calibration folder of the GUI."""

    def __init__(self, ctx: StudioContext, gui: viser.GuiApi) -> None:
        self.ctx = ctx
        self._sim_rig: CameraRig | None = None
        with gui.add_folder("Calibration", expand_by_default=False):
            self.picker = IdDropdown(gui, "Rig", "(no rig)")
            self.report = gui.add_markdown("")
            self.upload_rig = gui.add_upload_button("Add a rig (.json)", icon=viser.Icon.UPLOAD,
                                                    hint="a calibrated rig in the capture.rig JSON format")
            with gui.add_folder("Calibrate from board images", expand_by_default=False):
                gui.add_markdown("Upload a .zip with one folder of ChArUco board images per camera.")
                self.squares = gui.add_vector2("Squares (x, y)", (7, 5), step=1, min=(2, 2), max=(40, 40))
                self.square_m = gui.add_number("Square (m)", 0.04, min=0.001, max=1.0, step=0.001)
                self.marker_m = gui.add_number("Marker (m)", 0.03, min=0.001, max=1.0, step=0.001)
                self.dictionary = gui.add_dropdown("Dictionary", ARUCO_DICTIONARIES, initial_value=ARUCO_DICTIONARIES[0])
                self.rig_name = gui.add_text("Rig name", "calibrated rig")
                self.upload_images = gui.add_upload_button("Calibrate from images (.zip)", icon=viser.Icon.CAMERA)
                self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.picker.on_pick(ctx.guard("Show rig", lambda event, rid: self.show(rid)))
        self.upload_rig.on_upload(ctx.guard("Add rig", self._add_rig))
        self.upload_images.on_upload(ctx.guard("Calibrate rig", self._calibrate))
        ctx.on("rigs", self.refresh)
        ctx.on("demo", self._demo_loaded)

    def board(self) -> dict:
        """The ChArUco board as the service's calibration takes it."""
        sx, sy = (int(v) for v in self.squares.value)
        return {"squares_x": sx, "squares_y": sy, "square_length": float(self.square_m.value),
                "marker_length": float(self.marker_m.value), "dictionary": self.dictionary.value}

    def refresh(self, select: str | None = None) -> None:
        pairs = [(SIM_RIG, "simulated capture rig (ground truth)")] if self._sim_rig is not None else []
        pairs += [(r.id, f"{r.name} ({len(r.cameras)} cameras)") for r in self.ctx.service.list_rigs()]
        self.picker.refresh(pairs, select)

    def show(self, rig_id: str) -> None:
        """Draw the rig and its report."""
        if rig_id == SIM_RIG:
            rig, report = self._sim_rig, {"source": "the simulation's camera poses and intrinsics (exact)"}
        else:
            info = self.ctx.service.get_rig(rig_id)
            rig, report = CameraRig.from_dict(info.rig, label=f"rig {rig_id}"), info.report
        self.ctx.scene.show_rig(rig)
        self.report.content = rig_report(rig, report)

    def _demo_loaded(self, data) -> None:
        self._sim_rig = data.rig if data.rig is not None else self.ctx.scene.shown_rig
        self.refresh(select=SIM_RIG)
        self.report.content = rig_report(self._sim_rig, None) if self._sim_rig is not None else ""

    def _add_rig(self, event: viser.GuiEvent) -> None:
        upload = self.upload_rig.value
        info = self.ctx.service.add_rig(upload.content, PurePosixPath(upload.name).stem)
        self.ctx.notify(event.client, "Rig added", f"{info.name}: {', '.join(info.cameras)}")
        self.ctx.emit("rigs")
        self.picker.select(info.id)

    def _calibrate(self, event: viser.GuiEvent) -> None:
        images = board_images_from_zip(self.upload_images.value.content)
        job = self.ctx.service.calibrate_rig(images, self.board(), self.rig_name.value or None)
        self.progress.visible = True
        client = event.client

        def wait() -> None:
            try:
                done = self.ctx.wait_job(job.id, lambda j: setattr(self.progress, "value", 100 * j.progress))
            finally:
                self.progress.visible = False
            if done is None:
                return
            if done.state != "succeeded":
                raise job_failed(done)
            self.ctx.emit("rigs")
            rig_id = (done.result or {}).get("rig_id")
            if rig_id:
                self.picker.select(rig_id)
            self.ctx.notify(client, "Rig calibrated", f"{sum(len(v) for v in images.values())} images")

        self.ctx.spawn("Calibrate rig", wait, client)
