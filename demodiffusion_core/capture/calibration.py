"""Camera calibration from ChArUco board views: intrinsics per camera, then the rig.

Intrinsics (`calibrate_intrinsics`): the board's corners in each image, then
`cv2.calibrateCamera` (pinhole + k1, k2, p1, p2, k3). Views with too few corners, or
with corners on one line, are rejected before; views whose reprojection error stays
above a threshold are rejected one at a time (worst first) and the fit repeated.

Rig (`calibrate_rig`): each camera sees the board at the same instants (views).
Per camera and view, `cv2.solvePnP` gives the board's pose in the camera; these
relative poses are chained from the reference view outwards into one frame, then a
bundle adjustment (`bundle.bundle_adjust`) refines all camera and board poses
together. The user gives the board's pose in the robot base frame at the reference
view (T_world_board), so the rig comes out in the robot frame:
    T_world_cam = T_world_board_ref @ T_board_ref_cam.

Reprojection errors are Euclidean distances in pixels; "RMS" is the root mean square
of those distances over corners (what `cv2.calibrateCamera` returns).
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import cv2
import numpy as np

from demodiffusion_core.capture.bundle import BundleResult, Observations, bundle_adjust
from demodiffusion_core.capture.charuco import BoardDetection, CharucoBoardSpec, CharucoFinder
from demodiffusion_core.capture.rig import Camera, CameraRig
from demodiffusion_core.checks import as_array
from demodiffusion_core.errors import DemoDiffusionError, DemoFormatError, ValidationError

Progress = Callable[[float, str], None]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")

#: Coverage grid: the image is split into COVERAGE_GRID x COVERAGE_GRID cells.
COVERAGE_GRID = 4


class CalibrationError(DemoDiffusionError):
    """Calibration could not be done from the views given."""


@dataclass(frozen=True)
class CalibrationOptions:
    """How views are screened and what is estimated.

    Attributes:
        min_corners: fewest board corners a view needs to be used.
        min_views: fewest usable views for an intrinsics fit.
        max_view_error_px: views whose RMS reprojection error exceeds this are rejected.
        fix_k3: estimate k1, k2, p1, p2 only (k3 = 0); for narrow lenses with few views.
        zero_tangent: no tangential distortion (p1 = p2 = 0).
    """

    min_corners: int = 8
    min_views: int = 4
    max_view_error_px: float = 1.0
    fix_k3: bool = False
    zero_tangent: bool = False

    def __post_init__(self) -> None:
        if int(self.min_corners) < 4:
            raise ValidationError(f"min_corners: {self.min_corners}, expected >= 4 (a pose needs 4 points)")
        if int(self.min_views) < 1:
            raise ValidationError(f"min_views: {self.min_views}, expected >= 1")
        if not self.max_view_error_px > 0:
            raise ValidationError(f"max_view_error_px: {self.max_view_error_px}, expected > 0 pixels")


@dataclass(frozen=True)
class ViewError:
    """One camera's reprojection error on one view.

    Attributes:
        camera: camera name ("" for a single-camera intrinsics fit).
        view: view name (image file stem, frame name, or index).
        corners: corners used.
        rms_px: RMS reprojection distance over those corners, pixels.
    """

    camera: str
    view: str
    corners: int
    rms_px: float

    def to_dict(self) -> dict:
        d = {"view": self.view, "corners": self.corners, "rms_px": self.rms_px}
        return ({"camera": self.camera} | d) if self.camera else d


@dataclass(frozen=True)
class RejectedView:
    """A view left out, and why."""

    camera: str
    view: str
    reason: str

    def to_dict(self) -> dict:
        d = {"view": self.view, "reason": self.reason}
        return ({"camera": self.camera} | d) if self.camera else d


@dataclass(frozen=True, eq=False)
class IntrinsicsResult:
    """One camera's intrinsics and how well they fit.

    Attributes:
        K: (3, 3) intrinsics, pixels.
        dist: (5,) distortion (k1, k2, p1, p2, k3).
        rms_px: RMS reprojection distance over all used corners, pixels.
        image_size: (width, height), pixels.
        views_used: names of the views in the fit.
        T_cam_board: (len(views_used), 4, 4) the board's pose in each used view, metres.
        view_errors: per used view.
        rejected: views left out, with reasons.
        coverage: fraction of the COVERAGE_GRID^2 image cells holding a used corner.
        warnings: advice on the view set (coverage, tilt, count).
    """

    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    image_size: tuple[int, int]
    views_used: tuple[str, ...]
    T_cam_board: np.ndarray
    view_errors: tuple[ViewError, ...]
    rejected: tuple[RejectedView, ...]
    coverage: float
    warnings: tuple[str, ...]

    def to_dict(self) -> dict:
        return {
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "rms_px": self.rms_px,
            "image_size": list(self.image_size),
            "views_used": len(self.views_used),
            "views_rejected": [r.to_dict() for r in self.rejected],
            "per_view": [e.to_dict() for e in self.view_errors],
            "coverage": self.coverage,
            "warnings": list(self.warnings),
        }


@dataclass(frozen=True)
class CameraSummary:
    """One camera's share of a rig calibration.

    Attributes:
        rms_px: RMS reprojection distance of its corners after the bundle adjustment.
        views: views it contributed.
        corners: corners it contributed.
        max_view_rms_px: its worst view.
        intrinsics_rms_px: RMS of its own intrinsics fit (None if intrinsics were given).
    """

    rms_px: float
    views: int
    corners: int
    max_view_rms_px: float
    intrinsics_rms_px: float | None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class CalibrationReport:
    """What a rig calibration did and how well it fits.

    Attributes:
        rms_px: RMS reprojection distance over every corner used, after the adjustment.
        initial_rms_px: the same before it (chained PnP poses).
        per_camera: camera name -> summary.
        view_errors: per (camera, view) used.
        rejected: (camera, view) pairs left out, with reasons.
        warnings: advice (coverage, cameras with few shared views, ...).
        reference_view: the view whose board pose defines the world frame.
        views_used: views in the adjustment.
        refined_intrinsics: whether the adjustment refined the intrinsics.
        evaluations: residual evaluations in the adjustment.
    """

    rms_px: float
    initial_rms_px: float
    per_camera: dict[str, CameraSummary]
    view_errors: tuple[ViewError, ...]
    rejected: tuple[RejectedView, ...]
    warnings: tuple[str, ...]
    reference_view: str
    views_used: tuple[str, ...]
    refined_intrinsics: bool
    evaluations: int = 0

    def to_dict(self) -> dict:
        return {
            "rms_px": self.rms_px,
            "initial_rms_px": self.initial_rms_px,
            "per_camera": {k: v.to_dict() for k, v in self.per_camera.items()},
            "per_view": [e.to_dict() for e in self.view_errors],
            "views_rejected": [r.to_dict() for r in self.rejected],
            "warnings": list(self.warnings),
            "reference_view": self.reference_view,
            "views_used": list(self.views_used),
            "refined_intrinsics": self.refined_intrinsics,
            "evaluations": self.evaluations,
        }


# --------------------------------------------------------------------------- input


def load_image(path: str | os.PathLike) -> np.ndarray:
    """(H, W) uint8 grayscale image from a file; `DemoFormatError` naming it if unreadable."""
    path = Path(path)
    if not path.is_file():
        raise DemoFormatError(f"{path}: no such image file")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None or img.size == 0:
        raise DemoFormatError(f"{path}: cannot be decoded as an image (corrupt or not an image file)")
    return img


def image_files(folder: str | os.PathLike) -> list[Path]:
    """The image files in a folder, sorted by name; errors if there is no folder or no image."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DemoFormatError(f"{folder}: not a folder, expected a folder of board images")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise DemoFormatError(f"{folder}: no image files ({', '.join(IMAGE_SUFFIXES)})")
    return files


def load_image_folder(folder: str | os.PathLike) -> tuple[list[str], list[np.ndarray]]:
    """(names = file stems, images) of every image in a folder, sorted by name."""
    files = image_files(folder)
    stems = [p.stem for p in files]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise DemoFormatError(f"{folder}: several images share the names {dup} (different extensions)")
    return stems, [load_image(p) for p in files]


def read_video_frames(path: str | os.PathLike, every: int = 10, max_frames: int | None = None
                      ) -> tuple[list[str], list[np.ndarray]]:
    """Every `every`-th frame of a video file as grayscale, named "frame_000120".

    Args:
        path: any file OpenCV's video backends read.
        every: sample one frame in this many (from frame 0).
        max_frames: stop after this many samples (None: the whole video).
    """
    path = Path(path)
    if int(every) < 1:
        raise ValidationError(f"every: {every}, expected >= 1 (sample one frame in N)")
    if not path.is_file():
        raise DemoFormatError(f"{path}: no such video file")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise DemoFormatError(f"{path}: cannot be opened as a video")
        names, frames, i = [], [], 0
        while max_frames is None or len(frames) < max_frames:
            ok = cap.grab()
            if not ok:
                break
            if i % every == 0:
                ok, frame = cap.retrieve()
                if not ok:
                    raise DemoFormatError(f"{path}: frame {i} cannot be decoded")
                frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame)
                names.append(f"frame_{i:06d}")
            i += 1
    finally:
        cap.release()
    if not frames:
        raise DemoFormatError(f"{path}: no frames could be read from the video")
    return names, frames


def load_rig_folder(folder: str | os.PathLike) -> tuple[list[str], dict[str, list[np.ndarray]]]:
    """Read DIR/<camera>/<view>.<ext>: one subfolder per camera, same image names in each.

    Returns:
        (view names sorted, {camera: images in that order}), cameras sorted by name.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DemoFormatError(f"{folder}: not a folder, expected one subfolder of images per camera")
    cams = sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not cams:
        raise DemoFormatError(f"{folder}: no camera subfolders, expected DIR/<camera>/<view>.png")
    stems = {c.name: [p.stem for p in image_files(c)] for c in cams}
    all_names = sorted(set().union(*stems.values()))
    problems = []
    for cam, names in stems.items():
        missing = sorted(set(all_names) - set(names))
        if missing:
            problems.append(f"{cam} lacks {missing[:8]}{' ...' if len(missing) > 8 else ''}")
    if problems:
        raise DemoFormatError(
            f"{folder}: image names differ between cameras ({'; '.join(problems)}); expected the same, "
            "time-aligned image names in every camera folder"
        )
    views = {}
    for c in cams:
        names, images = load_image_folder(c)
        order = {n: i for i, n in enumerate(names)}
        views[c.name] = [images[order[n]] for n in all_names]
    return all_names, views


# --------------------------------------------------------------------------- intrinsics


def _rms(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(np.asarray(err) ** 2, axis=-1)))) if len(err) else float("nan")


def _screen(det: BoardDetection | None, options: CalibrationOptions) -> str | None:
    """Why a detection cannot be used, or None."""
    if det is None:
        return "no image"
    if det.n == 0:
        return "no board found" + (f" ({det.markers} markers but no corners)" if det.markers else "")
    if det.n < options.min_corners:
        return f"only {det.n} corners, need >= {options.min_corners}"
    if det.collinear():
        return f"its {det.n} corners lie on one line"
    return None


def _detect_all(images: Sequence[np.ndarray | None], finder: CharucoFinder, names: Sequence[str],
                progress: Progress | None, span: tuple[float, float], label: str) -> list[BoardDetection | None]:
    out = []
    for i, (img, name) in enumerate(zip(images, names)):
        if img is None:
            out.append(None)
        else:
            try:
                out.append(finder.detect(img))
            except ValidationError as exc:
                raise ValidationError(f"{label}view {name}: {exc}") from exc
        if progress is not None:
            progress(span[0] + (span[1] - span[0]) * (i + 1) / len(images), f"{label}detecting board {i + 1}/{len(images)}")
    return out


def _image_size(images: Sequence[np.ndarray | None], names: Sequence[str], label: str) -> tuple[int, int]:
    sizes = {}
    for img, name in zip(images, names):
        if img is not None:
            h, w = np.asarray(img).shape[:2]
            sizes.setdefault((w, h), []).append(name)
    if not sizes:
        raise CalibrationError(f"{label}no images given")
    if len(sizes) > 1:
        seen = "; ".join(f"{w}x{h}: {v[:5]}" for (w, h), v in sizes.items())
        raise CalibrationError(f"{label}images differ in size ({seen}); expected one size per camera")
    return next(iter(sizes))


def _coverage(points: list[np.ndarray], image_size: tuple[int, int]) -> tuple[float, list[str]]:
    """Fraction of grid cells holding a corner, and names of the empty ones."""
    w, h = image_size
    g = COVERAGE_GRID
    hit = np.zeros((g, g), bool)
    for p in points:
        c = np.clip((p[:, 0] / w * g).astype(int), 0, g - 1)
        r = np.clip((p[:, 1] / h * g).astype(int), 0, g - 1)
        hit[r, c] = True
    empty = [f"row {r + 1} col {c + 1}" for r, c in zip(*np.nonzero(~hit))]
    return float(hit.mean()), empty


def _tilt_deg(T_cam_board: np.ndarray) -> np.ndarray:
    """(V,) angle between each board's normal and the camera's optical axis, degrees."""
    nz = np.abs(T_cam_board[:, 2, 2])
    return np.degrees(np.arccos(np.clip(nz, 0, 1)))


def _pose(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, float).reshape(3)
    return T


def _view_errors(det: BoardDetection, K: np.ndarray, dist: np.ndarray, T: np.ndarray) -> np.ndarray:
    proj, _ = cv2.projectPoints(det.object_points, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, dist)
    return proj.reshape(-1, 2) - det.image_points


def _no_board_message(label: str, spec: CharucoBoardSpec, names: Sequence[str], n_images: int) -> str:
    shown = ", ".join(names[:10]) + (f", ... ({len(names)} in all)" if len(names) > 10 else "")
    return (f"{label}no {spec.describe()} found in any of the {n_images} images ({shown}); "
            "check --squares, --square-size/--marker-size ratio and --dictionary against the printed board")


def intrinsics_from_detections(
    detections: Sequence[BoardDetection | None],
    names: Sequence[str],
    image_size: tuple[int, int],
    spec: CharucoBoardSpec,
    options: CalibrationOptions = CalibrationOptions(),
    camera: str = "",
) -> IntrinsicsResult:
    """`cv2.calibrateCamera` on detected corners, with view screening and rejection.

    Args:
        detections: per view (None = no image).
        names: view names, same length.
        image_size: (width, height), pixels.
        camera: camera name for messages and the report ("" for a lone camera).
    """
    label = f"camera {camera}: " if camera else ""
    rejected: list[RejectedView] = []
    used: list[int] = []
    for i, det in enumerate(detections):
        why = _screen(det, options)
        if why is None:
            used.append(i)
        elif det is not None:
            rejected.append(RejectedView(camera, names[i], why))
    if all(det is None or det.n == 0 for det in detections):
        seen = [n for n, d in zip(names, detections) if d is not None]
        raise CalibrationError(_no_board_message(label, spec, seen, len(seen)))
    flags = (cv2.CALIB_FIX_K3 if options.fix_k3 else 0) | (cv2.CALIB_ZERO_TANGENT_DIST if options.zero_tangent else 0)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    while True:
        if len(used) < options.min_views:
            why = "; ".join(f"{r.view}: {r.reason}" for r in rejected[:12])
            raise CalibrationError(
                f"{label}only {len(used)} usable board views, need >= {options.min_views}"
                + (f" (rejected: {why})" if why else "")
                + "; add views with the whole board in sight, tilted and at several distances"
            )
        obj = [detections[i].object_points.astype(np.float32) for i in used]
        img = [detections[i].image_points.astype(np.float32) for i in used]
        try:
            _, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, image_size, None, None, flags=flags,
                                                           criteria=criteria)
        except cv2.error as exc:
            raise CalibrationError(f"{label}OpenCV could not calibrate from views {[names[i] for i in used][:12]} "
                                   f"({str(exc).strip().splitlines()[-1]}); add varied, tilted views") from exc
        dist = np.asarray(dist, float).reshape(-1)[:5]
        poses = [_pose(r, t) for r, t in zip(rvecs, tvecs)]
        errs = [_view_errors(detections[i], K, dist, T) for i, T in zip(used, poses)]
        rms_view = np.array([_rms(e) for e in errs])
        worst = int(np.argmax(rms_view))
        if rms_view[worst] <= options.max_view_error_px or len(used) <= options.min_views:
            break
        rejected.append(RejectedView(camera, names[used[worst]],
                                     f"reprojection error {rms_view[worst]:.2f} px > {options.max_view_error_px:g} px"))
        del used[worst]
    warnings = []
    bad = [names[i] for i, e in zip(used, rms_view) if e > options.max_view_error_px]
    if bad:
        warnings.append(f"{label}views {bad} keep errors above {options.max_view_error_px:g} px "
                        f"(kept to stay at the minimum of {options.min_views} views)")
    coverage, empty = _coverage([detections[i].image_points for i in used], image_size)
    if empty:
        warnings.append(f"{label}corners cover {round(coverage * COVERAGE_GRID ** 2)} of {COVERAGE_GRID ** 2} cells "
                        f"of a {COVERAGE_GRID}x{COVERAGE_GRID} image grid; none in {', '.join(empty)}: "
                        "distortion there is extrapolated, add views with the board there")
    T_cam_board = np.stack(poses)
    tilts = _tilt_deg(T_cam_board)
    if tilts.max() < 20:
        warnings.append(f"{label}the board is never tilted more than {tilts.max():.0f} deg from facing the camera; "
                        "tilt it 30-45 deg in some views so the focal length is well determined")
    if len(used) < 10:
        warnings.append(f"{label}only {len(used)} views used; 10-20 varied views give steadier intrinsics")
    all_err = np.concatenate(errs)
    return IntrinsicsResult(
        K=as_array("K", K, (3, 3)),
        dist=as_array("dist", dist, (5,)),
        rms_px=_rms(all_err),
        image_size=(int(image_size[0]), int(image_size[1])),
        views_used=tuple(names[i] for i in used),
        T_cam_board=as_array("T_cam_board", T_cam_board, (None, 4, 4)),
        view_errors=tuple(ViewError(camera, names[i], detections[i].n, float(e)) for i, e in zip(used, rms_view)),
        rejected=tuple(rejected),
        coverage=coverage,
        warnings=tuple(warnings),
    )


def calibrate_intrinsics(
    images: Sequence[np.ndarray],
    board: CharucoBoardSpec,
    *,
    names: Sequence[str] | None = None,
    options: CalibrationOptions = CalibrationOptions(),
    progress: Progress | None = None,
) -> IntrinsicsResult:
    """One camera's K and distortion from images of the board.

    Args:
        images: (H, W) grayscale or (H, W, 3) BGR images, all the same size.
        board: the printed board.
        names: a name per image for the report (default "0", "1", ...).
        options: screening and model options.
        progress: called with (fraction in [0, 1], message).
    """
    images = list(images)
    names = [str(i) for i in range(len(images))] if names is None else [str(n) for n in names]
    if len(names) != len(images):
        raise ValidationError(f"names: {len(names)} names for {len(images)} images, expected one each")
    if not images:
        raise CalibrationError("no images given, expected board views")
    size = _image_size(images, names, "")
    dets = _detect_all(images, CharucoFinder(board), names, progress, (0.0, 0.9), "")
    result = intrinsics_from_detections(dets, names, size, board, options)
    if progress is not None:
        progress(1.0, f"RMS {result.rms_px:.3f} px over {len(result.views_used)} views")
    return result


# --------------------------------------------------------------------------- rig


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _check_intrinsics(cam: str, value: object) -> tuple[np.ndarray, np.ndarray]:
    try:
        K, dist = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ValidationError(f"intrinsics[{cam!r}]: expected a (K, dist) pair") from None
    return as_array(f"intrinsics[{cam!r}] K", K, (3, 3)), as_array(f"intrinsics[{cam!r}] dist", np.ravel(dist), (5,))


def _check_rig_inputs(
    views: Mapping[str, Sequence[np.ndarray | None]],
    view_names: Sequence[str] | None,
    reference_view: int | str,
    T_world_board: np.ndarray | None,
    intrinsics: Mapping[str, tuple[np.ndarray, np.ndarray]] | None,
) -> tuple[list[str], list[str], int, np.ndarray, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(camera names, view names, reference index, T_world_board, given intrinsics), validated."""
    cams = list(views)
    if not cams:
        raise CalibrationError("views: no cameras given, expected camera name -> images")
    lengths = {c: len(views[c]) for c in cams}
    if len(set(lengths.values())) != 1:
        raise CalibrationError(f"views: cameras have different numbers of views {lengths}; expected one image "
                               "(or None) per camera per view")
    L = lengths[cams[0]]
    if L == 0:
        raise CalibrationError("views: no views given")
    names = [str(i) for i in range(L)] if view_names is None else [str(n) for n in view_names]
    if len(names) != L or len(set(names)) != L:
        raise ValidationError(f"view_names: {len(names)} names ({len(set(names))} distinct) for {L} views, "
                              "expected one distinct name per view")
    if isinstance(reference_view, str):
        if reference_view not in names:
            raise ValidationError(f"reference_view: {reference_view!r} is not a view name, expected one of "
                                  f"{names[:10]}{' ...' if L > 10 else ''}")
        ref = names.index(reference_view)
    else:
        ref = int(reference_view)
        if not 0 <= ref < L:
            raise ValidationError(f"reference_view: {reference_view}, expected an index in [0, {L})")
    T = np.eye(4) if T_world_board is None else np.array(as_array("T_world_board", T_world_board, (4, 4)))
    R = T[:3, :3]
    if np.linalg.norm(R.T @ R - np.eye(3)) > 1e-6 or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValidationError("T_world_board: not a rigid transform (rotation part must be a proper rotation, "
                              "last row [0, 0, 0, 1])")
    given = {c: _check_intrinsics(c, v) for c, v in (intrinsics or {}).items()}
    unknown = sorted(set(given) - set(cams))
    if unknown:
        raise ValidationError(f"intrinsics: cameras {unknown} have no views, expected names among {cams}")
    return cams, names, ref, T, given


def _board_poses(
    dets: Sequence[BoardDetection | None], K: np.ndarray, dist: np.ndarray, options: CalibrationOptions,
    camera: str, names: Sequence[str], rejected: list[RejectedView],
) -> dict[int, np.ndarray]:
    """View index -> T_cam_board (PnP, IPPE then Levenberg-Marquardt) for the usable views of one camera."""
    poses = {}
    for j, det in enumerate(dets):
        why = _screen(det, options)
        if why is not None:
            if det is not None:
                rejected.append(RejectedView(camera, names[j], why))
            continue
        try:
            ok, rvec, tvec = cv2.solvePnP(det.object_points, det.image_points, K, dist, flags=cv2.SOLVEPNP_IPPE)
        except cv2.error:
            ok = False
        err = float("inf")
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(det.object_points, det.image_points, K, dist, rvec, tvec)
            T = _pose(rvec, tvec)
            err = _rms(_view_errors(det, K, dist, T))
        if err > options.max_view_error_px:
            rejected.append(RejectedView(camera, names[j], f"board pose fit error {err:.2f} px > "
                                         f"{options.max_view_error_px:g} px"))
            continue
        poses[j] = T
    return poses


def _chain_poses(
    cams: list[str], n_views: int, ref: int, T_world_board_ref: np.ndarray,
    T_cb: dict[tuple[str, int], np.ndarray], corners: dict[tuple[str, int], int], names: Sequence[str],
) -> tuple[dict[str, np.ndarray], dict[int, np.ndarray]]:
    """Initial T_cam_world per camera and T_world_board per view, spread out from the reference view.

    A camera is placed from a placed view it sees (the one where it sees most corners);
    a view is placed from a placed camera that sees it; repeated until nothing changes.
    """
    T_cw: dict[str, np.ndarray] = {}
    T_wb: dict[int, np.ndarray] = {ref: T_world_board_ref}
    grew = True
    while grew:
        grew = False
        for c in cams:
            links = [(corners[(c, j)], j) for j in T_wb if (c, j) in T_cb]
            if c not in T_cw and links:
                j = max(links)[1]
                T_cw[c] = T_cb[(c, j)] @ _rigid_inverse(T_wb[j])
                grew = True
        for j in range(n_views):
            links = [(corners[(c, j)], c) for c in T_cw if (c, j) in T_cb]
            if j not in T_wb and links:
                c = max(links)[1]
                T_wb[j] = _rigid_inverse(T_cw[c]) @ T_cb[(c, j)]
                grew = True
    lost = [c for c in cams if c not in T_cw]
    if lost:
        raise CalibrationError(
            f"cameras {lost} never see the board in a view shared (directly or through other cameras) with the "
            f"reference view {names[ref]!r}; add views where the board is visible to them and to a linked camera"
        )
    return T_cw, T_wb


@dataclass(frozen=True, eq=False)
class _Adjusted:
    """The bundle adjustment's outcome over the (camera, view) pairs it kept."""

    ba: BundleResult
    pairs: tuple[tuple[str, int], ...]
    owner: np.ndarray  # (M,) index into pairs of each corner
    pair_rms: np.ndarray  # (len(pairs),) RMS per pair, pixels
    initial_rms_px: float


def _adjust(
    cams: list[str], ref: int, K: dict[str, np.ndarray], dist: dict[str, np.ndarray],
    T_cw: dict[str, np.ndarray], T_wb: dict[int, np.ndarray], pairs: list[tuple[str, int]],
    dets: dict[str, list[BoardDetection | None]], names: Sequence[str], refine_intrinsics: bool,
    options: CalibrationOptions, rejected: list[RejectedView], warnings: list[str], progress: Progress | None,
) -> _Adjusted:
    """Bundle-adjust, then drop the worst (camera, view) pair while it exceeds the error threshold."""
    cam_index = {c: i for i, c in enumerate(cams)}
    K_arr, d_arr = np.stack([K[c] for c in cams]), np.stack([dist[c] for c in cams])
    T_cw_arr = np.stack([T_cw[c] for c in cams])
    T_wb = dict(T_wb)
    pairs = sorted(pairs, key=lambda p: (p[1], cam_index[p[0]]))
    initial = None
    while True:
        missing = [c for c in cams if all(pc != c for pc, _ in pairs)]
        if missing:
            raise CalibrationError(f"cameras {missing} have no usable views left after rejecting poor views")
        view_index = {j: i for i, j in enumerate(sorted({j for _, j in pairs} | {ref}))}
        owner = np.concatenate([np.full(dets[c][j].n, p) for p, (c, j) in enumerate(pairs)])
        obs = Observations(
            camera=np.concatenate([np.full(dets[c][j].n, cam_index[c]) for c, j in pairs]),
            view=np.concatenate([np.full(dets[c][j].n, view_index[j]) for c, j in pairs]),
            object_points=np.concatenate([dets[c][j].object_points for c, j in pairs]),
            image_points=np.concatenate([dets[c][j].image_points for c, j in pairs]),
        )
        if progress is not None:
            progress(0.75, f"bundle adjustment: {len(cams)} cameras, {len(view_index)} views, {len(owner)} corners")
        ba = bundle_adjust(obs, K_arr, d_arr, T_cw_arr, np.stack([T_wb[j] for j in view_index]), view_index[ref],
                           refine_intrinsics=refine_intrinsics, fix_k3=options.fix_k3)
        initial = ba.initial_rms_px if initial is None else initial
        pair_rms = np.array([_rms(ba.residuals[owner == p]) for p in range(len(pairs))])
        worst = int(np.argmax(pair_rms))
        if pair_rms[worst] <= options.max_view_error_px:
            break
        c, j = pairs[worst]
        others = [p for p in pairs if p[1] == j and p != (c, j)]
        if j == ref and not others:
            warnings.append(f"reference view {names[ref]!r} keeps an error of {pair_rms[worst]:.2f} px in camera {c}")
            break
        rejected.append(RejectedView(c, names[j], f"reprojection error after adjustment {pair_rms[worst]:.2f} px "
                                     f"> {options.max_view_error_px:g} px"))
        pairs.remove((c, j))
        if len(others) == 1 and j != ref:  # a view left with one camera constrains nothing
            rejected.append(RejectedView(others[0][0], names[j], "no other camera saw the board in this view"))
            pairs.remove(others[0])
        # Start the next round from this solution.
        T_cw_arr, K_arr, d_arr = ba.T_cam_world, ba.K, ba.dist
        T_wb.update({jj: ba.T_world_board[i] for jj, i in view_index.items()})
    if not ba.converged:
        warnings.append(f"bundle adjustment stopped after {ba.evaluations} evaluations without converging "
                        f"({ba.message}); the poses may be off, add varied views")
    return _Adjusted(ba, tuple(pairs), owner, pair_rms, float(initial))


def calibrate_rig(
    views: Mapping[str, Sequence[np.ndarray | None]],
    board: CharucoBoardSpec,
    intrinsics: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    T_world_board: np.ndarray | None = None,
    *,
    view_names: Sequence[str] | None = None,
    reference_view: int | str = 0,
    refine_intrinsics: bool = False,
    options: CalibrationOptions = CalibrationOptions(),
    progress: Progress | None = None,
) -> tuple[CameraRig, CalibrationReport]:
    """All cameras' intrinsics and poses in the robot frame from shared board views.

    Args:
        views: camera name -> one image per view (same number L for every camera; None
            where that camera has no image at that instant). Views are instants: the
            board must not move between the cameras' images of one view.
        board: the printed board.
        intrinsics: camera name -> (K (3, 3), dist (5,)) for cameras calibrated before;
            the others are calibrated from these views (far, similar rig views give
            weaker intrinsics than close-up ones: calibrate them first where you can).
        T_world_board: (4, 4) the board's pose in the robot base frame at the reference
            view, metres (None: identity, the world is that board frame).
        view_names: L names for the report (default "0", "1", ...).
        reference_view: index or name of the view whose board pose is T_world_board.
        refine_intrinsics: let the bundle adjustment refine intrinsics too.
        options: screening and model options.
        progress: called with (fraction in [0, 1], message).

    Returns:
        (rig, report): the rig has world "robot_base". Its accuracy in that frame is
        bounded by how well the board's pose is seen in the reference view.
    """
    cams, names, ref, T_wb_ref, given = _check_rig_inputs(views, view_names, reference_view, T_world_board, intrinsics)
    L = len(names)

    # 1. Corners in every image.
    finder = CharucoFinder(board)
    dets: dict[str, list[BoardDetection | None]] = {}
    sizes: dict[str, tuple[int, int]] = {}
    for k, c in enumerate(cams):
        sizes[c] = _image_size(views[c], names, f"camera {c}: ")
        span = (0.6 * k / len(cams), 0.6 * (k + 1) / len(cams))
        dets[c] = _detect_all(views[c], finder, names, progress, span, f"camera {c}: ")
    if all(d is None or d.n == 0 for c in cams for d in dets[c]):
        n_images = sum(d is not None for c in cams for d in dets[c])
        raise CalibrationError(_no_board_message("", board, names, n_images).replace(
            "images (", f"images of cameras {cams} (views "))

    # 2. Intrinsics: given, or from each camera's own views.
    K, dist, intr_rms = {}, {}, {}
    rejected: list[RejectedView] = []
    warnings: list[str] = []
    for c in cams:
        if c in given:
            K[c], dist[c] = given[c]
            intr_rms[c] = None
        else:
            res = intrinsics_from_detections(dets[c], names, sizes[c], board, options, camera=c)
            K[c], dist[c], intr_rms[c] = res.K, res.dist, res.rms_px
            warnings.extend(res.warnings)
    if progress is not None:
        progress(0.7, "intrinsics done; board poses")

    # 3. The board's pose in each camera per view, chained outwards from the reference view.
    T_cb = {(c, j): T for c in cams for j, T in _board_poses(dets[c], K[c], dist[c], options, c, names, rejected).items()}
    if not any(j == ref for _, j in T_cb):
        raise CalibrationError(
            f"reference view {names[ref]!r}: no camera sees the board there with >= {options.min_corners} corners; "
            "choose a view where it is well seen as the reference (the one whose board pose you measured)"
        )
    T_cw, T_wb = _chain_poses(cams, L, ref, T_wb_ref, T_cb, {p: dets[p[0]][p[1]].n for p in T_cb}, names)
    # With fixed intrinsics a view seen by one camera only constrains nothing.
    pairs = []
    for c, j in T_cb:
        if j == ref or refine_intrinsics or sum((cc, j) in T_cb for cc in cams) >= 2:
            pairs.append((c, j))
        else:
            rejected.append(RejectedView(c, names[j], "no other camera saw the board in this view"))

    # 4. Bundle adjustment with rejection of poor (camera, view) pairs.
    adj = _adjust(cams, ref, K, dist, T_cw, T_wb, pairs, dets, names, refine_intrinsics, options, rejected, warnings,
                  progress)

    # 5. The rig and the report.
    ba = adj.ba
    cameras, summaries, view_errors = [], {}, []
    for i, c in enumerate(cams):
        cameras.append(Camera(c, sizes[c][0], sizes[c][1], ba.K[i], ba.dist[i], _rigid_inverse(ba.T_cam_world[i])))
        mine = [p for p, (pc, _) in enumerate(adj.pairs) if pc == c]
        view_errors += [ViewError(c, names[adj.pairs[p][1]], int(np.sum(adj.owner == p)), float(adj.pair_rms[p]))
                        for p in mine]
        mask = np.isin(adj.owner, mine)
        summaries[c] = CameraSummary(
            rms_px=_rms(ba.residuals[mask]), views=len(mine), corners=int(mask.sum()),
            max_view_rms_px=float(adj.pair_rms[mine].max()), intrinsics_rms_px=intr_rms[c],
        )
        if len(mine) < 3:
            warnings.append(f"camera {c}: only {len(mine)} shared views; its pose rests on few board poses, add views")
    report = CalibrationReport(
        rms_px=ba.rms_px,
        initial_rms_px=adj.initial_rms_px,
        per_camera=summaries,
        view_errors=tuple(view_errors),
        rejected=tuple(rejected),
        warnings=tuple(warnings),
        reference_view=names[ref],
        views_used=tuple(names[j] for j in sorted({j for _, j in adj.pairs})),
        refined_intrinsics=refine_intrinsics,
        evaluations=ba.evaluations,
    )
    if progress is not None:
        progress(1.0, f"rig calibrated: RMS {adj.initial_rms_px:.3f} -> {ba.rms_px:.3f} px")
    return CameraRig(tuple(cameras), "robot_base"), report
