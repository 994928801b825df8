"""Calibrated cameras: the rig JSON format, projection, and the release importer.

A rig is a list of pinhole cameras with Brown-Conrady distortion (OpenCV's
k1, k2, p1, p2, k3) and their poses in one world frame, the robot base. Camera axes
follow OpenCV: x right, y down, z forward (the viewing direction).

The JSON format:
    {"world": "robot_base",
     "cameras": [{"name", "serial" (optional), "width", "height",
                  "K" (3x3), "dist" ([k1, k2, p1, p2, k3]), "T_world_cam" (4x4)}]}
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.checks import as_array
from demodiffusion_core.errors import DemoFormatError, ValidationError

#: How far from a rotation the stored R of a rig may be (Frobenius norm of R^T R - I).
ROTATION_TOLERANCE = 1e-6


def _check_intrinsics(name: str, K: np.ndarray) -> None:
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0):
        raise ValidationError(f"{name}: focal lengths fx={fx}, fy={fy}, expected > 0")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValidationError(f"{name}: {K.tolist()}, expected an upper-triangular K with K[2] = [0, 0, 1]")
    if K[0, 1] != 0:
        # OpenCV's camera model (projectPoints, undistortPoints, calibrateCamera) has no skew.
        raise ValidationError(f"{name}: skew K[0, 1] = {K[0, 1]}, expected 0 (OpenCV's pinhole model has no skew)")
    if not (np.isfinite(cx) and np.isfinite(cy)):
        raise ValidationError(f"{name}: principal point ({cx}, {cy}) is not finite")


def _check_rigid(name: str, T: np.ndarray) -> None:
    R = T[:3, :3]
    err = float(np.linalg.norm(R.T @ R - np.eye(3)))
    if err > ROTATION_TOLERANCE or np.linalg.det(R) < 0:
        raise ValidationError(
            f"{name}: rotation part is {err:.2e} from orthonormal (det {np.linalg.det(R):.4f}), "
            f"expected a proper rotation (tolerance {ROTATION_TOLERANCE:g}); re-orthonormalize it first"
        )
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValidationError(f"{name}: last row {T[3].tolist()}, expected [0, 0, 0, 1]")


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Attributes:
        name: unique within its rig.
        width, height: image size in pixels.
        K: (3, 3) intrinsics, pixels.
        dist: (5,) OpenCV distortion (k1, k2, p1, p2, k3).
        T_world_cam: (4, 4) pose of the camera (OpenCV axes) in the world frame, metres.
        serial: device serial number, if known.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    T_world_cam: np.ndarray
    serial: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValidationError(f"name: {self.name!r}, expected a non-empty string")
        label = f"camera {self.name!r}"
        for attr in ("width", "height"):
            v = getattr(self, attr)
            if isinstance(v, bool) or not float(v).is_integer() or int(v) <= 0:
                raise ValidationError(f"{label} {attr}: {v!r}, expected a positive integer (pixels)")
            object.__setattr__(self, attr, int(v))
        object.__setattr__(self, "K", as_array(f"{label} K", self.K, (3, 3)))
        _check_intrinsics(f"{label} K", self.K)
        object.__setattr__(self, "dist", as_array(f"{label} dist", self.dist, (5,)))
        object.__setattr__(self, "T_world_cam", as_array(f"{label} T_world_cam", self.T_world_cam, (4, 4)))
        _check_rigid(f"{label} T_world_cam", self.T_world_cam)
        if self.serial is not None and not isinstance(self.serial, str):
            object.__setattr__(self, "serial", str(self.serial))

    @property
    def T_cam_world(self) -> np.ndarray:
        """(4, 4) world -> camera transform."""
        R, t = self.T_world_cam[:3, :3], self.T_world_cam[:3, 3]
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ t
        return T

    @property
    def projection_matrix(self) -> np.ndarray:
        """(3, 4) P = K [R | t] of the undistorted pinhole, world points to pixels."""
        return self.K @ self.T_cam_world[:3]

    @property
    def center(self) -> np.ndarray:
        """(3,) optical centre in the world frame, metres."""
        return self.T_world_cam[:3, 3].copy()

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 3) camera-frame points."""
        T = self.T_cam_world
        return np.asarray(points, float) @ T[:3, :3].T + T[:3, 3]

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points to distorted pixels, as `cv2.projectPoints` does.

        Args:
            points: (..., 3) world points, metres.

        Returns:
            (..., 2) pixel coordinates; NaN for points at or behind the camera plane
            (and wherever the input is NaN).
        """
        pc = self.to_camera(points)
        z = pc[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            x = np.where(z > 0, pc[..., 0] / z, np.nan)
            y = np.where(z > 0, pc[..., 1] / z, np.nan)
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        K = self.K
        u = K[0, 0] * xd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        return np.stack([u, v], axis=-1)

    def in_image(self, pixels: np.ndarray) -> np.ndarray:
        """(..., 2) pixels -> (...,) bool, True inside [0, width) x [0, height)."""
        u, v = pixels[..., 0], pixels[..., 1]
        with np.errstate(invalid="ignore"):
            return (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)

    def to_dict(self) -> dict:
        d = {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "T_world_cam": self.T_world_cam.tolist(),
        }
        if self.serial is not None:
            d["serial"] = self.serial
        return d


@dataclass(frozen=True, eq=False)
class CameraRig:
    """Cameras calibrated into one world frame.

    Attributes:
        cameras: the cameras, names unique.
        world: name of the world frame ("robot_base").
    """

    cameras: tuple[Camera, ...]
    world: str = "robot_base"
    _index: dict = field(init=False, repr=False)

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams:
            raise ValidationError("cameras: empty, expected at least one camera")
        if not all(isinstance(c, Camera) for c in cams):
            raise ValidationError("cameras: expected Camera objects")
        names = [c.name for c in cams]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValidationError(f"cameras: duplicate names {dup}, expected unique names")
        if not isinstance(self.world, str) or not self.world:
            raise ValidationError(f"world: {self.world!r}, expected a frame name such as 'robot_base'")
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "_index", {c.name: c for c in cams})

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    def camera(self, name: str) -> Camera:
        try:
            return self._index[name]
        except KeyError:
            raise ValidationError(f"camera {name!r} is not in the rig, expected one of {list(self.names)}") from None

    def subset(self, names: list[str] | tuple[str, ...]) -> "CameraRig":
        """The rig restricted to `names`, in that order."""
        return CameraRig(tuple(self.camera(n) for n in names), self.world)

    @property
    def projection_matrices(self) -> np.ndarray:
        """(C, 3, 4) undistorted projection matrices."""
        return np.stack([c.projection_matrix for c in self.cameras])

    def project(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (C, ..., 2) pixels in every camera (NaN behind it)."""
        return np.stack([c.project(points) for c in self.cameras])

    def to_dict(self) -> dict:
        return {"world": self.world, "cameras": [c.to_dict() for c in self.cameras]}

    @classmethod
    def from_dict(cls, data: object, *, label: str = "rig") -> "CameraRig":
        if not isinstance(data, dict):
            raise DemoFormatError(f"{label}: top level is {type(data).__name__}, expected an object with 'cameras'")
        cams = data.get("cameras")
        if not isinstance(cams, list) or not cams:
            raise DemoFormatError(f"{label}: 'cameras' is {cams!r:.60}, expected a non-empty list")
        out = []
        for i, c in enumerate(cams):
            if not isinstance(c, dict):
                raise DemoFormatError(f"{label}: cameras[{i}] is {type(c).__name__}, expected an object")
            missing = [k for k in ("name", "width", "height", "K", "dist", "T_world_cam") if k not in c]
            if missing:
                raise DemoFormatError(f"{label}: cameras[{i}] lacks {missing}")
            try:
                out.append(Camera(
                    name=c["name"], width=c["width"], height=c["height"], K=c["K"], dist=c["dist"],
                    T_world_cam=c["T_world_cam"], serial=c.get("serial"),
                ))
            except (TypeError, ValueError) as exc:
                raise DemoFormatError(f"{label}: cameras[{i}]: {exc}") from exc
        try:
            return cls(tuple(out), data.get("world", "robot_base"))
        except ValidationError as exc:
            raise DemoFormatError(f"{label}: {exc}") from exc


def load_rig(source: str | os.PathLike | bytes) -> CameraRig:
    """Read a rig JSON file (path or the bytes of an upload), validated."""
    if isinstance(source, (bytes, bytearray)):
        label, text = "rig upload", bytes(source).decode("utf-8", errors="replace")
    else:
        path = Path(source)
        label = str(path)
        if not path.is_file():
            raise DemoFormatError(f"{label}: no such rig file")
        text = path.read_text(encoding="utf-8", errors="replace")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DemoFormatError(f"{label}: not JSON ({exc})") from exc
    return CameraRig.from_dict(data, label=label)


def save_rig(rig: CameraRig, path: str | os.PathLike) -> Path:
    """Write the rig as JSON, atomically."""
    text = json.dumps(rig.to_dict(), indent=2).encode()
    return atomic_write(path, lambda f: f.write(text))


# --------------------------------------------------------------------------- release


@dataclass(frozen=True)
class RotationRepair:
    """How far a camera's stored rotation was from a proper rotation.

    Attributes:
        camera: camera name.
        orthonormality_error: ||R^T R - I|| (Frobenius) of the stored R.
        determinant: det of the stored R (a proper rotation has +1).
        column_norms: norms of the stored columns.
        axis_change_deg: angle between each stored column (normalized) and the column
            of the rotation used, degrees (x, y, z).
    """

    camera: str
    orthonormality_error: float
    determinant: float
    column_norms: tuple[float, float, float]
    axis_change_deg: tuple[float, float, float]


def repair_release_rotation(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A proper rotation from the release's approximate camera orientation.

    The release stores R as camera axes (columns) in the robot frame, but not
    orthonormal, and its columns form a left-handed frame (det < 0): the first two
    columns are not OpenCV's x and y for the third column's viewing direction. We keep
    the first column as x and the third as the viewing direction z (the hand is in front
    of every camera that way), make z orthogonal to x, and rebuild y = z x x, the only
    right-handed completion. The authors rebuild the third column from the first two
    instead, which with these numbers points the camera away from the hand.

    Returns:
        (R_fixed, angles) with R_fixed (3, 3) in SO(3) and angles (3,) the change of
        each axis in degrees.
    """
    R = np.asarray(R, float)
    x = R[:, 0] / np.linalg.norm(R[:, 0])
    z = R[:, 2] - x * (x @ R[:, 2])
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    fixed = np.stack([x, y, z], axis=1)
    stored = R / np.linalg.norm(R, axis=0)
    cos = np.clip(np.abs(np.sum(stored * fixed, axis=0)), -1, 1)
    return fixed, np.degrees(np.arccos(cos))


def import_release_calibration(
    folder: str | os.PathLike, *, width: int = 640, height: int = 480
) -> tuple[CameraRig, list[RotationRepair]]:
    """Read the authors' calibration folder (camK_intrinsics.npy, camK_extrinsics.npy).

    Args:
        folder: the release's `camera_calibration` folder.
        width, height: image size of the streams (the release's camera.yaml: 640x480).

    Returns:
        (rig, repairs): cameras named cam1, cam2, ... (serials from camera.yaml when it
        is there) and, per camera, how far its rotation was from a rotation.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DemoFormatError(f"{folder}: not a folder, expected the release's camera_calibration folder")
    names = sorted(
        (p.name[: -len("_intrinsics.npy")] for p in folder.glob("*_intrinsics.npy")),
        key=lambda n: (len(n), n),
    )
    if not names:
        raise DemoFormatError(f"{folder}: no camK_intrinsics.npy files, expected the release's calibration")
    serials = _release_serials(folder / "camera.yaml")
    cams, repairs = [], []
    for name in names:
        ext_path = folder / f"{name}_extrinsics.npy"
        if not ext_path.is_file():
            raise DemoFormatError(f"{folder}: {name}_intrinsics.npy has no {name}_extrinsics.npy beside it")
        K = np.load(folder / f"{name}_intrinsics.npy")
        E = np.load(ext_path)
        if K.shape != (3, 3) or E.shape != (3, 4):
            raise DemoFormatError(f"{folder}: {name} intrinsics {K.shape} / extrinsics {E.shape}, expected (3, 3) / (3, 4)")
        R = E[:, :3]
        fixed, angles = repair_release_rotation(R)
        T = np.eye(4)
        T[:3, :3] = fixed
        T[:3, 3] = E[:, 3]
        cams.append(Camera(name, width, height, K, np.zeros(5), T, serial=serials.get(name)))
        repairs.append(RotationRepair(
            camera=name,
            orthonormality_error=float(np.linalg.norm(R.T @ R - np.eye(3))),
            determinant=float(np.linalg.det(R)),
            column_norms=tuple(float(v) for v in np.linalg.norm(R, axis=0)),
            axis_change_deg=tuple(float(v) for v in angles),
        ))
    return CameraRig(tuple(cams), "robot_base"), repairs


def _release_serials(path: Path) -> dict[str, str]:
    """Camera name -> device serial from the release's camera.yaml (active entries only)."""
    if not path.is_file():
        return {}
    try:
        import yaml
    except ImportError:  # pragma: no cover - pyyaml comes with our dependencies
        return {}
    data = yaml.safe_load(path.read_text()) or {}
    out = {}
    for name, entry in data.items():
        cfg = (entry or {}).get("camera_cfg", {}) if isinstance(entry, dict) else {}
        if "device_id" in cfg:
            out[str(name)] = str(cfg["device_id"])
    return out
