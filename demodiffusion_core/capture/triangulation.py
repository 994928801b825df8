"""Robust multi-view triangulation of hand keypoints, vectorized over frames and keypoints.

For every (frame, keypoint), with C cameras (C is small, 2-8):
1. Undistort the detections with each camera's distortion (to normalized coordinates).
2. RANSAC over view subsets: every pair of views that saw the keypoint proposes a
   point (two-view DLT); each proposal is scored in all views by its number of
   inliers (reprojection error under `ransac_threshold_px`, in front of the camera),
   ties broken by the inliers' truncated squared error (MSAC). All pairs are tried:
   with C <= 8 that is at most 28 proposals, evaluated for all points at once.
   When another proposal has as many inliers, from other views, and lies elsewhere
   (it reprojects more than twice the threshold from the best one's inliers), the
   keypoint is ambiguous (two views agreeing by chance along an epipolar line) and
   left invalid.
3. A confidence-weighted DLT over the best proposal's inliers, then Levenberg-Marquardt
   refinement of the confidence-weighted reprojection error (batched 3x3 solves). The
   confidence acts as an inverse-variance weight on each view's squared residual, in
   both. The inliers are re-selected against the refined point and the fit repeated.
4. A keypoint is valid when at least `min_views` inliers support it, their rays meet
   at a usable angle, and the point lies in front of them. Otherwise it is invalid:
   NaN, never zero.

Work happens in the cameras' normalized image coordinates, with the world origin moved
to the mean camera centre for conditioning; errors are converted to pixels with each
camera's K. The reported reprojection error is measured against the original
(distorted) detections with the full camera model.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable

import numpy as np

from demodiffusion_core.capture.keypoints2d import Keypoints2D
from demodiffusion_core.capture.rig import Camera, CameraRig
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.types import NUM_KEYPOINTS, HandTrajectory

Progress = Callable[[int, int], None]
"""Called as `progress(done, total)` with counts of (frame, keypoint) points."""


@dataclass(frozen=True)
class TriangulationConfig:
    """How keypoints are triangulated.

    Attributes:
        min_views: fewest inlier views a valid keypoint needs (>= 2).
        ransac_threshold_px: a view is an inlier of a point when the point reprojects
            within this many pixels of its detection. About 4 sigma of the detection
            noise: the default suits detectors accurate to about 1 px.
        refine: run the nonlinear (Levenberg-Marquardt) refinement of the reprojection
            error after the DLT; without it the DLT point is returned.
        refine_iterations: most LM iterations (each one batched 3x3 solve per point);
            a point stops when its step falls below 10 nm.
        min_ray_angle_deg: the widest angle between the rays of a point's inlier views
            must reach this, degrees; below it the depth is not determined and the
            keypoint is invalid.
        min_confidence: detections with confidence at or below this are ignored.
        chunk_points: points (frame x keypoint) processed per batch with 4 cameras
            (about 100 MB); with more cameras the batch shrinks in proportion to
            views x view pairs, so memory stays about the same.
    """

    min_views: int = 2
    ransac_threshold_px: float = 3.0
    refine: bool = True
    refine_iterations: int = 10
    min_ray_angle_deg: float = 2.0
    min_confidence: float = 0.0
    chunk_points: int = 32768

    def __post_init__(self) -> None:
        if isinstance(self.min_views, bool) or not isinstance(self.min_views, (int, np.integer)) or self.min_views < 2:
            raise ValidationError(f"min_views: {self.min_views!r}, expected an integer >= 2")
        if not (np.isfinite(self.ransac_threshold_px) and self.ransac_threshold_px > 0):
            raise ValidationError(f"ransac_threshold_px: {self.ransac_threshold_px!r}, expected pixels > 0")
        if self.refine_iterations < 0:
            raise ValidationError(f"refine_iterations: {self.refine_iterations!r}, expected >= 0")
        if not 0 <= self.min_ray_angle_deg < 90:
            raise ValidationError(f"min_ray_angle_deg: {self.min_ray_angle_deg!r}, expected degrees in [0, 90)")
        if not 0 <= self.min_confidence < 1:
            raise ValidationError(f"min_confidence: {self.min_confidence!r}, expected a number in [0, 1)")
        if self.chunk_points < 1:
            raise ValidationError(f"chunk_points: {self.chunk_points!r}, expected >= 1")


@dataclass(frozen=True, eq=False)
class Triangulation:
    """Triangulated keypoints and how well each is supported.

    Attributes:
        points: (T, 21, 3) float64 metres in the rig's world frame; NaN where invalid.
        valid: (T, 21) bool.
        reprojection_error_px: (T, 21) RMS reprojection error over the inlier views,
            pixels, against the detections as given (distorted); NaN where invalid.
        inlier_views: (T, 21, C) bool, the views that support each valid point.
        seen_views: (T, 21, C) bool, the views that reported the keypoint.
        view_error_px: (T, 21, C) reprojection error in every view that saw the
            keypoint, inlier or not, pixels; NaN where not seen or invalid.
        confidence: (T, 21) mean detection confidence of the inlier views; 0 where invalid.
        cameras: (C,) camera names, the order of the last axis above.
    """

    points: np.ndarray
    valid: np.ndarray
    reprojection_error_px: np.ndarray
    inlier_views: np.ndarray
    seen_views: np.ndarray
    view_error_px: np.ndarray
    confidence: np.ndarray
    cameras: tuple[str, ...]

    def __post_init__(self) -> None:
        T = self.valid.shape[0]
        C = len(self.cameras)
        expected = {
            "points": (T, NUM_KEYPOINTS, 3), "valid": (T, NUM_KEYPOINTS), "reprojection_error_px": (T, NUM_KEYPOINTS),
            "inlier_views": (T, NUM_KEYPOINTS, C), "seen_views": (T, NUM_KEYPOINTS, C),
            "view_error_px": (T, NUM_KEYPOINTS, C), "confidence": (T, NUM_KEYPOINTS),
        }
        for name, shape in expected.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ValidationError(f"{name}: shape {arr.shape}, expected {shape}")
            arr.setflags(write=False)
        if np.isfinite(self.points[~self.valid]).any():
            raise ValidationError("points: an invalid keypoint has coordinates, expected NaN wherever valid is False")
        if not np.isfinite(self.points[self.valid]).all():
            raise ValidationError("points: a valid keypoint is not finite")

    @property
    def num_frames(self) -> int:
        return self.valid.shape[0]

    def summary(self) -> dict:
        """JSON-ready figures: valid fraction, reprojection error, per-camera support."""
        err = self.reprojection_error_px[self.valid]
        seen = self.seen_views.reshape(-1, len(self.cameras))
        inl = self.inlier_views.reshape(-1, len(self.cameras))
        verr = self.view_error_px.reshape(-1, len(self.cameras))
        per_camera = {}
        for c, name in enumerate(self.cameras):
            n_seen = int(seen[:, c].sum())
            e = verr[inl[:, c], c]
            per_camera[name] = {
                "seen_fraction": n_seen / len(seen),
                "inlier_fraction": float(inl[:, c].sum() / n_seen) if n_seen else None,
                "reprojection_error_px_median": float(np.median(e)) if len(e) else None,
            }
        n_inl = self.inlier_views.sum(axis=-1)[self.valid]
        return {
            "frames": self.num_frames,
            "keypoints": int(self.valid.size),
            "valid_keypoints": int(self.valid.sum()),
            "valid_fraction": float(self.valid.mean()),
            "reprojection_error_px": {
                "median": float(np.median(err)) if len(err) else None,
                "p95": float(np.percentile(err, 95)) if len(err) else None,
                "max": float(err.max()) if len(err) else None,
            },
            "inlier_views_mean": float(n_inl.mean()) if len(n_inl) else None,
            "per_camera": per_camera,
        }


# --------------------------------------------------------------------------- geometry


def undistort_pixels(camera: Camera, pixels: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Remove lens distortion: (..., 2) distorted pixels -> (..., 2) normalized coordinates.

    The inverse of `Camera.project`'s distortion by fixed-point iteration, as OpenCV's
    `undistortPoints` does (with more iterations); returns x/z, y/z of the ray. NaN in,
    NaN out.
    """
    K = camera.K
    y = (pixels[..., 1] - K[1, 2]) / K[1, 1]
    x = (pixels[..., 0] - K[0, 2]) / K[0, 0]  # Camera rejects skew
    k1, k2, p1, p2, k3 = camera.dist
    if not np.any(camera.dist):
        return np.stack([x, y], axis=-1)
    x0, y0 = x, y
    for _ in range(iterations):
        r2 = x * x + y * y
        icdist = 1.0 / (1 + ((k3 * r2 + k2) * r2 + k1) * r2)
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x = (x0 - dx) * icdist
        y = (y0 - dy) * icdist
    return np.stack([x, y], axis=-1)


@dataclass(frozen=True, eq=False)
class _Views:
    """The rig as arrays, world origin shifted to `origin` for conditioning."""

    R: np.ndarray        # (C, 3, 3) world -> camera
    t: np.ndarray        # (C, 3)
    K2: np.ndarray       # (C, 2, 2) normalized -> pixel (upper-left of K)
    centers: np.ndarray  # (C, 3) in the shifted frame
    origin: np.ndarray   # (3,)

    @classmethod
    def from_rig(cls, rig: CameraRig) -> "_Views":
        T = np.stack([c.T_cam_world for c in rig.cameras])
        origin = np.mean([c.center for c in rig.cameras], axis=0)
        R, t = T[:, :3, :3], T[:, :3, 3] + T[:, :3, :3] @ origin
        K2 = np.stack([c.K[:2, :2] for c in rig.cameras])
        centers = np.stack([c.center for c in rig.cameras]) - origin
        return cls(R, t, K2, centers, origin)

    def to_camera(self, X: np.ndarray) -> np.ndarray:
        """(..., 3) points -> (..., C, 3) camera-frame points."""
        C = len(self.t)
        flat = X.reshape(-1, 3) @ self.R.reshape(C * 3, 3).T
        return flat.reshape(X.shape[:-1] + (C, 3)) + self.t

    def to_pixels(self, d: np.ndarray) -> np.ndarray:
        """(..., C, 2) normalized-coordinate offsets -> pixel offsets (K's upper-left 2x2)."""
        K2 = self.K2
        u = K2[:, 0, 0] * d[..., 0] + K2[:, 0, 1] * d[..., 1]
        return np.stack([u, K2[:, 1, 1] * d[..., 1]], axis=-1)

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) points -> normalized coordinates (..., C, 2) and depths (..., C)."""
        Xc = self.to_camera(X)
        z = Xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = Xc[..., :2] / z[..., None]
        return xn, z

    def pixel_error(self, X: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) points, (..., C, 2) normalized observations -> pixel errors (..., C), depths (..., C)."""
        xn, z = self.project(X)
        return np.linalg.norm(self.to_pixels(xn - obs), axis=-1), z


def _dlt_rows(views: _Views, obs: np.ndarray) -> np.ndarray:
    """Per-view normal matrices of the DLT rows: (N, C, 2) observations -> (N, C, 4, 4).

    The rows of view c are x P_c3 - P_c1 and y P_c3 - P_c2 for P_c = [R_c | t_c]; the
    normal matrix of any weighted view subset is the weighted sum of these.
    """
    P = np.concatenate([views.R, views.t[:, :, None]], axis=2)  # (C, 3, 4)
    obs0 = np.nan_to_num(obs)
    a1 = obs0[..., 0:1] * P[:, 2] - P[:, 0]  # (N, C, 4)
    a2 = obs0[..., 1:2] * P[:, 2] - P[:, 1]
    return a1[..., :, None] * a1[..., None, :] + a2[..., :, None] * a2[..., None, :]


def _solve3(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched 3x3 solve by the adjugate: (..., 3, 3), (..., 3) -> (..., 3); NaN where singular."""
    c0, c1, c2 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
    r0, r1, r2 = np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)
    det = np.sum(c0 * r0, axis=-1)
    scale = np.abs(A).max(axis=(-2, -1)) ** 3
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.stack([np.sum(r0 * b, -1), np.sum(r1 * b, -1), np.sum(r2 * b, -1)], axis=-1) / det[..., None]
    x[~(np.abs(det) > 1e-14 * scale)] = np.nan
    return x


def _solve_dlt(M: np.ndarray) -> np.ndarray:
    """(..., 4, 4) DLT normal matrices -> (..., 3) points (NaN where degenerate).

    Solves the DLT with the homogeneous coordinate fixed to 1 (the world origin is at
    the cameras' centroid, so no point of interest is at infinity).
    """
    return _solve3(M[..., :3, :3], -M[..., :3, 3])


def _lm_step(views: _Views, X: np.ndarray, obs: np.ndarray, w: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """One damped Gauss-Newton step for every point: (N, 3) -> (N, 3) steps (NaN where singular)."""
    R, K2 = views.R, views.K2
    Xc = views.to_camera(X)
    z = Xc[..., 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)[..., None]
    xn = Xc[..., :2] / zs
    r = views.to_pixels(xn - obs)  # (N, C, 2) pixels
    # d(x/z, y/z)/dX = (R_row{0,1} - (x/z, y/z) R_row2) / z; then K2 to pixels.
    Jn = (R[None, :, :2, :] - xn[..., :, None] * R[None, :, 2:3, :]) / zs[..., None]  # (N, C, 2, 3)
    J = np.stack([K2[:, 0, 0, None] * Jn[..., 0, :] + K2[:, 0, 1, None] * Jn[..., 1, :],
                  K2[:, 1, 1, None] * Jn[..., 1, :]], axis=-2)
    n = len(X)
    Jf = J.reshape(n, -1, 3)
    JtW = np.swapaxes(Jf * np.repeat(w, 2, axis=1)[..., None], 1, 2)  # (N, 3, 2C)
    H = JtW @ Jf
    g = (JtW @ r.reshape(n, -1, 1))[..., 0]
    diag = np.maximum(H[:, [0, 1, 2], [0, 1, 2]], 1e-12)
    return _solve3(H + (lam[:, None] * diag)[:, :, None] * np.eye(3), -g)


def _refine(views: _Views, X: np.ndarray, obs: np.ndarray, w: np.ndarray, iterations: int,
            tolerance_m: float = 1e-8) -> np.ndarray:
    """Levenberg-Marquardt on sum_c w_c |K2_c (proj_c(X) - obs_c)|^2, batched.

    Points whose step falls below `tolerance_m` stop iterating (DLT starts are close:
    two or three steps usually suffice).

    Args:
        X: (N, 3) starting points; obs: (N, C, 2) normalized; w: (N, C) weights, 0 = unused.
    """
    obs = np.nan_to_num(obs)
    X = X.copy()

    def cost(P: np.ndarray, o: np.ndarray, ww: np.ndarray) -> np.ndarray:
        xn, z = views.project(P)
        r = views.to_pixels(xn - o)
        c = np.sum(ww * np.sum(r * r, axis=-1), axis=-1)
        return np.where(np.all((z > 0) | (ww == 0), axis=-1), c, np.inf)

    current = cost(X, obs, w)
    lam = np.full(len(X), 1e-3)
    active = np.arange(len(X))
    for _ in range(iterations):
        if not len(active):
            break
        o, ww = obs[active], w[active]
        step = np.nan_to_num(_lm_step(views, X[active], o, ww, lam[active]))
        trial = X[active] + step
        new = cost(trial, o, ww)
        better = new < current[active]
        X[active[better]] = trial[better]
        current[active[better]] = new[better]
        lam[active] = np.where(better, lam[active] * 0.3, lam[active] * 10.0)
        moving = np.linalg.norm(step, axis=-1) > tolerance_m
        active = active[moving & (better | (lam[active] < 1e6))]
    return X


def _max_ray_angle(views: _Views, X: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(N, 3) points, (N, C) view mask -> (N,) widest angle between the masked views' rays, degrees."""
    rays = X[:, None, :] - views.centers[None]
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    cos = rays @ np.swapaxes(rays, 1, 2)
    pair = mask[:, :, None] & mask[:, None, :]
    cos = np.where(pair, cos, 1.0)
    return np.degrees(np.arccos(np.clip(cos.min(axis=(1, 2)), -1, 1)))


def _fit(views: _Views, outer: np.ndarray, obs: np.ndarray, w: np.ndarray, mask: np.ndarray,
         config: TriangulationConfig) -> np.ndarray:
    """Weighted DLT over `mask`'d views, then refinement: (N, 3)."""
    wm = np.where(mask, w, 0.0)
    X = _solve_dlt(np.sum(wm[..., None, None] * outer, axis=1))
    if config.refine and config.refine_iterations:
        ok = np.isfinite(X).all(axis=-1) & (mask.sum(axis=-1) >= 2)
        if ok.any():
            X[ok] = _refine(views, X[ok], obs[ok], wm[ok], config.refine_iterations)
    return X


def _ransac(views: _Views, outer: np.ndarray, obs: np.ndarray, seen: np.ndarray, thr: float) -> np.ndarray:
    """Every pair of views proposes a point; keep the best-supported proposal's inliers.

    Args:
        outer: (N, C, 4, 4) per-view DLT normal matrices; obs: (N, C, 2) normalized;
        seen: (N, C) bool; thr: inlier threshold, pixels.

    Returns:
        (N, C) bool inliers of the best proposal; no view where no pair is consistent
        or where the best proposal has a rival (see the module docstring).
    """
    N, C = seen.shape
    pairs = np.array(list(itertools.combinations(range(C), 2)))  # (P, 2)
    hyp = _solve_dlt(outer[:, pairs[:, 0]] + outer[:, pairs[:, 1]])  # (N, P, 3)
    err, z = views.pixel_error(hyp, obs[:, None])  # (N, P, C); NaN where not seen
    inl = seen[:, None] & (err < thr) & (z > 0)
    p = np.arange(len(pairs))
    own = inl[:, p, pairs[:, 0]] & inl[:, p, pairs[:, 1]]  # the proposal explains its own views
    count = inl.sum(axis=-1)
    msac = np.sum(np.where(inl, err * err, 0.0), axis=-1) / (thr * thr * (C + 1))  # < 1: only breaks ties
    score = np.where(own, count - msac, -np.inf)
    best = np.argmax(score, axis=1)
    found = np.isfinite(score[np.arange(N), best])
    mask = inl[np.arange(N), best] & found[:, None]
    rival = own & (count == count[np.arange(N), best][:, None]) & np.any(inl != mask[:, None], axis=-1)
    far = np.max(np.where(mask[:, None], np.nan_to_num(err, nan=np.inf), 0.0), axis=-1) > 2 * thr
    found &= ~np.any(rival & far, axis=1)
    return mask & found[:, None]


def _triangulate_chunk(views: _Views, obs: np.ndarray, w: np.ndarray, config: TriangulationConfig
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, C, 2) normalized observations, (N, C) weights (0 = not seen) -> points (N, 3),
    inliers (N, C), valid (N,), in the shifted frame."""
    seen = w > 0
    thr = config.ransac_threshold_px
    outer = _dlt_rows(views, obs)
    mask = _ransac(views, outer, obs, seen, thr)
    found = mask.any(axis=-1)
    X = _fit(views, outer, obs, w, mask, config)
    # Re-select the inliers against the refined point, and fit again where they changed.
    for _ in range(2):
        err, z = views.pixel_error(X, obs)
        new_mask = seen & (err < thr) & (z > 0) & found[:, None]
        changed = np.any(new_mask != mask, axis=-1) & (new_mask.sum(axis=-1) >= 2)
        if not changed.any():
            break
        mask = np.where(changed[:, None], new_mask, mask)
        X[changed] = _fit(views, outer[changed], obs[changed], w[changed], mask[changed], config)
    err, z = views.pixel_error(X, obs)
    mask &= (err < thr) & (z > 0)
    valid = np.isfinite(X).all(axis=-1) & (mask.sum(axis=-1) >= config.min_views)
    if valid.any():
        angle = np.zeros(len(X))
        angle[valid] = _max_ray_angle(views, X[valid], mask[valid])
        valid &= angle >= config.min_ray_angle_deg
    return X, mask & valid[:, None], valid


def triangulate(
    rig: CameraRig,
    kp: Keypoints2D,
    config: TriangulationConfig = TriangulationConfig(),
    *,
    progress: Progress | None = None,
) -> Triangulation:
    """Triangulate every keypoint of every frame from the views that saw it.

    Args:
        rig: the calibrated cameras; it must hold every camera named in `kp` (it may
            hold more).
        kp: the per-view detections (pixels as the cameras saw them, distorted).
        config: thresholds and refinement.
        progress: optional callback, `progress(done, total)` in points.

    Returns:
        The triangulated keypoints in the rig's world frame, invalid ones NaN.

    Raises:
        ValidationError: a camera of `kp` is not in the rig, or `kp` has fewer cameras
            than `config.min_views`.
    """
    missing = [c for c in kp.cameras if c not in rig.names]
    if missing:
        raise ValidationError(f"keypoints2d cameras {missing} are not in the rig, "
                              f"expected names among the rig's cameras {list(rig.names)}")
    if kp.num_cameras < config.min_views:
        raise ValidationError(f"keypoints2d has {kp.num_cameras} camera(s) {list(kp.cameras)}, expected at least "
                              f"min_views = {config.min_views} to triangulate")
    sub = rig.subset(kp.cameras)
    views = _Views.from_rig(sub)
    C, T = kp.num_cameras, kp.num_frames
    obs = np.stack([undistort_pixels(cam, kp.points[c]) for c, cam in enumerate(sub.cameras)], axis=-2)
    obs = obs.reshape(T * NUM_KEYPOINTS, C, 2)
    w = np.moveaxis(kp.confidence, 0, -1).reshape(T * NUM_KEYPOINTS, C)
    w = np.where((w > config.min_confidence) & np.isfinite(obs).all(axis=-1), w, 0.0)
    N = len(w)
    X = np.full((N, 3), np.nan)
    inliers = np.zeros((N, C), bool)
    valid = np.zeros(N, bool)
    work = C * (C - 1) // 2 * C  # hypotheses x views evaluated per point
    chunk = max(1, min(config.chunk_points, config.chunk_points * 24 // work))
    for start in range(0, N, chunk):
        sl = slice(start, min(start + chunk, N))
        X[sl], inliers[sl], valid[sl] = _triangulate_chunk(views, obs[sl], w[sl], config)
        if progress is not None:
            progress(sl.stop, N)
    X = X + views.origin
    X[~valid] = np.nan
    # Reprojection errors with the full camera model, against the detections as given.
    detections = np.moveaxis(kp.points, 0, -2).reshape(N, C, 2)
    reproj = np.stack([cam.project(X) for cam in sub.cameras], axis=1)  # (N, C, 2)
    view_err = np.linalg.norm(reproj - detections, axis=-1)
    view_err[w == 0] = np.nan
    with np.errstate(invalid="ignore"):
        rms = np.sqrt(np.sum(np.where(inliers, view_err, 0.0) ** 2, axis=-1) / np.maximum(inliers.sum(axis=-1), 1))
        conf = np.sum(np.where(inliers, w, 0.0), axis=-1) / np.maximum(inliers.sum(axis=-1), 1)
    rms[~valid] = np.nan
    conf[~valid] = 0.0
    shape = (T, NUM_KEYPOINTS)
    return Triangulation(
        points=X.reshape(shape + (3,)),
        valid=valid.reshape(shape),
        reprojection_error_px=rms.reshape(shape),
        inlier_views=inliers.reshape(shape + (C,)),
        seen_views=(w > 0).reshape(shape + (C,)),
        view_error_px=view_err.reshape(shape + (C,)),
        confidence=np.clip(conf, 0.0, 1.0).reshape(shape),
        cameras=kp.cameras,
    )


def to_hand_trajectory(
    tri: Triangulation,
    *,
    rate_hz: float,
    timestamps: np.ndarray | None = None,
    handedness: str = "right",
) -> HandTrajectory:
    """The raw (unfiltered) triangulation as a `HandTrajectory`.

    Args:
        tri: the triangulation.
        rate_hz: nominal frame rate, Hz.
        timestamps: (T,) seconds; default frame index / rate_hz.
        handedness: "right" or "left".

    The confidence of each keypoint is the mean detection confidence of its inlier views.
    """
    ts = np.arange(tri.num_frames, dtype=np.float64) / rate_hz if timestamps is None else timestamps
    return HandTrajectory(
        keypoints=tri.points, valid=tri.valid, timestamps=ts, rate_hz=rate_hz,
        handedness=handedness, confidence=tri.confidence,  # type: ignore[arg-type]
    )
