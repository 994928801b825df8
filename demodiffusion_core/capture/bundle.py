"""Bundle adjustment of a camera rig over board observations.

Unknowns: every camera's pose T_cam_world and every board pose T_world_board except
one, the reference board, whose pose fixes the world frame (the gauge). Optionally
each camera's intrinsics (fx, fy, cx, cy, k1, k2, p1, p2[, k3]) are refined too.
Residuals are the reprojection errors of all observed corners, in pixels, with
OpenCV's projection model (the one `cv2.projectPoints` and `Camera.project` use).
Solved with `scipy.optimize.least_squares` (trust-region reflective, Jacobian by
finite differences over its known sparsity: a corner depends only on its camera and
its board pose).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.spatial.transform import Rotation

from demodiffusion_core.errors import ValidationError


@dataclass(frozen=True, eq=False)
class Observations:
    """Board corners seen by the cameras (M of them).

    Attributes:
        camera: (M,) int camera index.
        view: (M,) int board-pose index.
        object_points: (M, 3) corner positions in the board frame, metres.
        image_points: (M, 2) observed pixels.
    """

    camera: np.ndarray
    view: np.ndarray
    object_points: np.ndarray
    image_points: np.ndarray

    def __post_init__(self) -> None:
        m = len(self.camera)
        if not (len(self.view) == len(self.object_points) == len(self.image_points) == m) or m == 0:
            raise ValidationError("observations: camera, view, object_points and image_points must share a length M > 0")


@dataclass(frozen=True, eq=False)
class BundleResult:
    """The adjusted rig.

    Attributes:
        T_cam_world: (C, 4, 4) world -> camera.
        T_world_board: (V, 4, 4) board poses in the world (the reference one unchanged).
        K: (C, 3, 3) intrinsics (unchanged unless refined).
        dist: (C, 5) distortion (unchanged unless refined).
        residuals: (M, 2) reprojection error (projected - observed), pixels.
        initial_rms_px: RMS reprojection distance at the start.
        rms_px: RMS reprojection distance at the end.
        evaluations: residual evaluations used.
        converged: the solver met a tolerance (False: it hit `max_evaluations`).
        message: the solver's stop reason.
    """

    T_cam_world: np.ndarray
    T_world_board: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    residuals: np.ndarray
    initial_rms_px: float
    rms_px: float
    evaluations: int
    converged: bool
    message: str


def project(K: np.ndarray, dist: np.ndarray, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """OpenCV's pinhole + (k1, k2, p1, p2, k3) projection, one camera per point.

    Args:
        K: (M, 3, 3); dist: (M, 5); R: (M, 3, 3) and t: (M, 3) world -> camera; X: (M, 3) world points.

    Returns:
        (M, 2) pixels.
    """
    pc = np.einsum("mij,mj->mi", R, X) + t
    x, y = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
    k1, k2, p1, p2, k3 = dist.T
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    u = K[:, 0, 0] * xd + K[:, 0, 1] * yd + K[:, 0, 2]
    v = K[:, 1, 1] * yd + K[:, 1, 2]
    return np.stack([u, v], 1)


def _to_vec(T: np.ndarray) -> np.ndarray:
    return np.concatenate([Rotation.from_matrix(T[..., :3, :3]).as_rotvec(), T[..., :3, 3]], axis=-1)


def _to_mat(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return Rotation.from_rotvec(v[:, :3]).as_matrix(), v[:, 3:]


def pose_matrix(v: np.ndarray) -> np.ndarray:
    """(..., 6) (rotation vector, translation) -> (..., 4, 4)."""
    v = np.asarray(v, float).reshape(-1, 6)
    T = np.tile(np.eye(4), (len(v), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = _to_mat(v)
    return T


def bundle_adjust(
    obs: Observations,
    K: np.ndarray,
    dist: np.ndarray,
    T_cam_world: np.ndarray,
    T_world_board: np.ndarray,
    reference_view: int,
    *,
    refine_intrinsics: bool = False,
    fix_k3: bool = False,
    max_evaluations: int = 200,
) -> BundleResult:
    """Refine camera poses, board poses (and optionally intrinsics) to minimize reprojection error.

    Args:
        obs: the corner observations.
        K: (C, 3, 3), dist: (C, 5): intrinsics (starting values if refined).
        T_cam_world: (C, 4, 4) initial world -> camera.
        T_world_board: (V, 4, 4) initial board poses; entry `reference_view` is held fixed.
        reference_view: index of the board pose that defines the world frame.
        refine_intrinsics: also refine fx, fy, cx, cy and distortion per camera.
        fix_k3: keep k3 at its starting value when refining intrinsics.
        max_evaluations: cap on residual evaluations (each costs a few ms).
    """
    C, V = len(T_cam_world), len(T_world_board)
    cam, view = np.asarray(obs.camera, int), np.asarray(obs.view, int)
    X, uv = np.asarray(obs.object_points, float), np.asarray(obs.image_points, float)
    M = len(cam)
    if cam.min() < 0 or cam.max() >= C or view.min() < 0 or view.max() >= V:
        raise ValidationError("observations: camera or view index out of range")
    if not 0 <= reference_view < V:
        raise ValidationError(f"reference_view: {reference_view}, expected an index below {V}")
    K, dist = np.asarray(K, float), np.asarray(dist, float)
    free = np.array([j for j in range(V) if j != reference_view], int)
    slot = np.full(V, -1)
    slot[free] = np.arange(len(free))
    n_intr = (8 if fix_k3 else 9) if refine_intrinsics else 0
    n_cam, n_board = 6 * C, 6 * len(free)

    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        cams = p[:n_cam].reshape(C, 6)
        boards = np.tile(_to_vec(T_world_board[reference_view]), (V, 1))
        boards[free] = p[n_cam:n_cam + n_board].reshape(-1, 6)
        Kc, dc = K.copy(), dist.copy()
        if n_intr:
            intr = p[n_cam + n_board:].reshape(C, n_intr)
            Kc[:, 0, 0], Kc[:, 1, 1], Kc[:, 0, 2], Kc[:, 1, 2] = intr[:, :4].T
            dc[:, : n_intr - 4] = intr[:, 4:]
        return cams, boards, Kc, dc

    def residuals(p: np.ndarray) -> np.ndarray:
        cams, boards, Kc, dc = unpack(p)
        Rc, tc = _to_mat(cams)
        Rb, tb = _to_mat(boards)
        Xw = np.einsum("mij,mj->mi", Rb[view], X) + tb[view]
        return (project(Kc[cam], dc[cam], Rc[cam], tc[cam], Xw) - uv).ravel()

    p0 = [_to_vec(T_cam_world).ravel(), _to_vec(T_world_board[free]).ravel()]
    if n_intr:
        p0.append(np.column_stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], dist[:, : n_intr - 4]]).ravel())
    p0 = np.concatenate(p0)

    # Each corner's two residuals depend on its camera's pose (and intrinsics) and its board's pose.
    cols = [6 * cam[:, None] + np.arange(6)]
    if n_intr:
        cols.append(n_cam + n_board + n_intr * cam[:, None] + np.arange(n_intr))
    has_board = slot[view] >= 0
    board_cols = np.where(has_board[:, None], n_cam + 6 * slot[view][:, None] + np.arange(6), -1)
    cols.append(board_cols)
    cols = np.concatenate(cols, axis=1)  # (M, k), -1 = none
    rr = np.repeat(np.arange(M)[:, None], cols.shape[1], 1)
    keep = cols >= 0
    r_idx = np.concatenate([2 * rr[keep], 2 * rr[keep] + 1])
    c_idx = np.concatenate([cols[keep], cols[keep]])
    sparsity = coo_matrix((np.ones(len(r_idx), np.int8), (r_idx, c_idx)), shape=(2 * M, len(p0))).tocsr()

    r0 = residuals(p0)
    sol = least_squares(residuals, p0, jac_sparsity=sparsity, method="trf", x_scale="jac",
                        ftol=1e-8, xtol=1e-8, max_nfev=max_evaluations)
    cams, boards, Kc, dc = unpack(sol.x)
    res = sol.fun.reshape(M, 2)
    return BundleResult(
        T_cam_world=pose_matrix(cams),
        T_world_board=pose_matrix(boards),
        K=Kc,
        dist=dc,
        residuals=res,
        initial_rms_px=float(np.sqrt(np.mean(np.sum(r0.reshape(M, 2) ** 2, 1)))),
        rms_px=float(np.sqrt(np.mean(np.sum(res ** 2, 1)))),
        evaluations=int(sol.nfev),
        converged=bool(sol.status > 0),
        message=str(sol.message),
    )
