"""Benchmark: our robust triangulation against OpenCV and aniposelib, side by side.

The data is the issue's synthetic ground truth: the real release demo (282 frames,
5922 keypoints) projected into the simulation's 4 capture cameras with 1 px noise, 15%
outliers shifted 40-120 px and 10% dropouts (seed 0). On it, in one run:
- ours: `capture.triangulation.triangulate` (all-pairs RANSAC, weighted DLT, LM);
- OpenCV: `cv2.triangulatePoints` on the two most confident views of each keypoint
  (plain two-view DLT, no outlier rejection; undistorted with `cv2.undistortPoints`);
- aniposelib: `CameraGroup.triangulate_ransac` (it tries every subset of views and
  keeps the lowest mean reprojection error). aniposelib pulls opencv-contrib-python,
  so it lives in its own environment, `.venv-anipose` (git-ignored), created here on
  first use with `python -m venv` and `pip install aniposelib==0.8.0`. It runs in a
  subprocess (`bench/anipose_runner.py`) that times only the triangulation, after an
  untimed warm-up. It is slow, so it gets the first `ANIPOSE_FRAMES` frames; ours and
  OpenCV are measured on that same slice for the ratios, and on the whole demo.

Error: distance to the true keypoint (median mm, and the share of the keypoints a
method returns that are more than 30 mm off). Throughput: keypoints (frame x joint,
seen or not) per second. Target: ours >= 10x aniposelib's throughput at equal or
lower error.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from bench.retarget import bundled_demo
from demodiffusion_core.capture.keypoints2d import Keypoints2D
from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.capture.synthetic_views import GroundTruthMask, ViewCorruption, synthetic_views
from demodiffusion_core.capture.triangulation import triangulate

REPO_ROOT = Path(__file__).resolve().parents[1]
ANIPOSE_ENV = REPO_ROOT / ".venv-anipose"
ANIPOSE_REQUIREMENT = "aniposelib==0.8.0"
ANIPOSE_FRAMES = 40
SEED = 0
TARGET_SPEEDUP = 10.0
BAD_MM = 30.0


def synthetic_data(seed: int = SEED) -> tuple[CameraRig, np.ndarray, Keypoints2D, GroundTruthMask]:
    """The sim rig, the true (T, 21, 3) keypoints, their corrupted views and the ground truth."""
    from demodiffusion_core.sim.capture_rig import rig_from_model
    from demodiffusion_core.sim.scene import build_scene

    rig = rig_from_model(build_scene())
    truth = bundled_demo().keypoints
    det, gt = synthetic_views(rig, truth, ViewCorruption(), np.random.default_rng(seed))
    return rig, truth, det, gt


def _best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


# --------------------------------------------------------------------------- baselines


def opencv_two_best_views(rig: CameraRig, det: Keypoints2D) -> np.ndarray:
    """`cv2.triangulatePoints` on each keypoint's two most confident views: (T, 21, 3), NaN with < 2 views."""
    sub = rig.subset(det.cameras)
    C = det.num_cameras
    obs = np.stack([undistort_pixels_cv2(cam, det.points[c]) for c, cam in enumerate(sub.cameras)], axis=-2)
    obs = obs.reshape(-1, C, 2)
    conf = np.moveaxis(det.confidence, 0, -1).reshape(-1, C)
    order = np.argsort(-conf, axis=1)[:, :2]
    enough = np.take_along_axis(conf, order, axis=1)[:, 1] > 0
    Rt = [cam.T_cam_world[:3] for cam in sub.cameras]
    out = np.full((len(obs), 3), np.nan)
    for i in range(C):
        for j in range(C):
            sel = enough & (order[:, 0] == i) & (order[:, 1] == j)
            if sel.any():
                h = cv2.triangulatePoints(Rt[i], Rt[j], obs[sel, i].T, obs[sel, j].T)
                out[sel] = (h[:3] / h[3]).T
    return out.reshape(det.points.shape[1:3] + (3,))


def undistort_pixels_cv2(cam, pixels: np.ndarray) -> np.ndarray:
    """OpenCV's undistortion to normalized coordinates, NaN kept."""
    flat = pixels.reshape(-1, 2)
    out = np.full_like(flat, np.nan)
    ok = np.isfinite(flat).all(axis=1)
    if ok.any():
        out[ok] = cv2.undistortPoints(flat[ok].reshape(-1, 1, 2), cam.K, cam.dist).reshape(-1, 2)
    return out.reshape(pixels.shape)


def ensure_anipose_env() -> Path:
    """The Python of `.venv-anipose`, created (venv + pip install) when missing."""
    python = ANIPOSE_ENV / "bin" / "python"
    check = [str(python), "-c", "import aniposelib"]
    if python.exists() and subprocess.run(check, capture_output=True).returncode == 0:
        return python
    print(f"creating {ANIPOSE_ENV} with {ANIPOSE_REQUIREMENT} (once)...", file=sys.stderr)
    for cmd in ([sys.executable, "-m", "venv", str(ANIPOSE_ENV)],
                [str(python), "-m", "pip", "install", "-q", ANIPOSE_REQUIREMENT]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            raise RuntimeError(f"{' '.join(cmd[:3])} ... failed (exit {proc.returncode}): {' | '.join(tail)}")
    return python


def run_anipose(rig: CameraRig, det: Keypoints2D, repeats: int = 1, warmup: int = 42) -> dict:
    """aniposelib's `triangulate_ransac` in its own environment: points (T, 21, 3), seconds, version."""
    python = ensure_anipose_env()
    sub = rig.subset(det.cameras)
    T = [cam.T_cam_world for cam in sub.cameras]
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(
            src,
            K=np.stack([c.K for c in sub.cameras]), dist=np.stack([c.dist for c in sub.cameras]),
            rvec=np.stack([cv2.Rodrigues(t[:3, :3])[0].ravel() for t in T]), tvec=np.stack([t[:3, 3] for t in T]),
            size=np.array([[c.width, c.height] for c in sub.cameras]),
            points=det.points.reshape(det.num_cameras, -1, 2), repeats=np.int64(repeats), warmup=np.int64(warmup),
        )
        env = dict(os.environ, JAX_PLATFORMS="cpu")
        proc = subprocess.run([str(python), str(REPO_ROOT / "bench" / "anipose_runner.py"), str(src), str(dst)],
                              capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            tail = proc.stderr.strip().splitlines()[-3:]
            raise RuntimeError(f"anipose_runner failed (exit {proc.returncode}): {' | '.join(tail)}")
        with np.load(dst) as out:
            return {"points": out["points3d"].reshape(det.points.shape[1:3] + (3,)),
                    "seconds": float(out["seconds"]), "version": str(out["version"])}


# --------------------------------------------------------------------------- figures


def accuracy(points: np.ndarray, truth: np.ndarray, gt: GroundTruthMask) -> dict:
    """Error figures of (T, 21, 3) points (NaN = the method returned nothing)."""
    returned = np.isfinite(points).all(axis=-1)
    err = 1e3 * np.linalg.norm(points - truth, axis=-1)[returned]
    unsupported = gt.correct_views < 2
    return {
        "returned_fraction": float(returned.mean()),
        "median_mm": float(np.median(err)) if len(err) else None,
        "over_30mm_percent": float(100 * np.mean(err > BAD_MM)) if len(err) else None,
        "unsupported_flagged_percent": float(100 * np.mean(~returned[unsupported])) if unsupported.any() else None,
    }


def _method(points: np.ndarray, seconds: float, truth: np.ndarray, gt: GroundTruthMask) -> dict:
    n = points.shape[0] * points.shape[1]
    return accuracy(points, truth, gt) | {"seconds": seconds, "points_per_s": n / seconds}


def _slice_gt(gt: GroundTruthMask, frames: int) -> GroundTruthMask:
    return GroundTruthMask(gt.visible[:, :frames], gt.correct[:, :frames], gt.outlier[:, :frames], gt.dropped[:, :frames])


def run(repeats: int = 5) -> dict:
    """All methods on the same synthetic data; returns JSON-ready figures."""
    rig, truth, det, gt = synthetic_data()
    T = det.num_frames
    n = min(ANIPOSE_FRAMES, T)
    part = Keypoints2D(det.cameras, det.points[:, :n], det.confidence[:, :n])
    part_truth, part_gt = truth[:n], _slice_gt(gt, n)
    triangulate(rig, det)  # warm up
    result: dict = {
        "data": {"frames": T, "keypoints": T * 21, "cameras": len(det.cameras), "seed": SEED,
                 "corruption": "1 px noise, 15% outliers shifted 40-120 px, 10% dropouts"},
        "repeats": repeats, "target_speedup": TARGET_SPEEDUP,
        "opencv_baseline": "cv2.triangulatePoints on the two most confident views, no outlier rejection",
    }
    s, tri = _best_of(lambda: triangulate(rig, det), repeats)
    s_cv, cv_pts = _best_of(lambda: opencv_two_best_views(rig, det), repeats)
    result["full"] = {"ours": _method(tri.points, s, truth, gt), "opencv": _method(cv_pts, s_cv, truth, gt)}
    s, tri = _best_of(lambda: triangulate(rig, part), repeats)
    s_cv, cv_pts = _best_of(lambda: opencv_two_best_views(rig, part), repeats)
    sliced = {"frames": n, "ours": _method(tri.points, s, part_truth, part_gt),
              "opencv": _method(cv_pts, s_cv, part_truth, part_gt)}
    try:
        ani = run_anipose(rig, part)
    except (RuntimeError, OSError) as exc:
        sliced["anipose"] = {"error": str(exc)}
    else:
        sliced["anipose"] = _method(ani["points"], ani["seconds"], part_truth, part_gt) | {"version": ani["version"]}
        ours, a = sliced["ours"], sliced["anipose"]
        result["ratios"] = {
            "throughput_ours_over_anipose": ours["points_per_s"] / a["points_per_s"],
            "median_error_ours_over_anipose": ours["median_mm"] / a["median_mm"],
            "over_30mm_ours_minus_anipose_points": ours["over_30mm_percent"] - a["over_30mm_percent"],
        }
        result["target_met"] = bool(
            result["ratios"]["throughput_ours_over_anipose"] >= TARGET_SPEEDUP
            and ours["median_mm"] <= a["median_mm"] and ours["over_30mm_percent"] <= a["over_30mm_percent"]
        )
    result["slice"] = sliced
    o, c = result["full"]["ours"], result["full"]["opencv"]
    result["ratios_opencv"] = {"throughput_ours_over_opencv": o["points_per_s"] / c["points_per_s"],
                               "median_error_ours_over_opencv": o["median_mm"] / c["median_mm"]}
    return result


def _row(name: str, m: dict) -> str:
    if "error" in m:
        return f"  {name:10s} not run: {m['error']}"
    flagged = m["unsupported_flagged_percent"]
    return (f"  {name:10s} median {m['median_mm']:6.2f} mm   >30 mm {m['over_30mm_percent']:5.2f}%   "
            f"returned {100 * m['returned_fraction']:5.1f}%   unsupported flagged {flagged:5.1f}%   "
            f"{m['points_per_s']:12,.0f} keypoints/s")


def describe(r: dict) -> str:
    d = r["data"]
    lines = [f"triangulation of {d['frames']} frames x 21 keypoints, {d['cameras']} views, {d['corruption']}:"]
    lines += [_row("ours", r["full"]["ours"]), _row("opencv", r["full"]["opencv"])]
    s = r["slice"]
    lines.append(f"first {s['frames']} frames (aniposelib is slow):")
    lines += [_row(name, s[name]) for name in ("ours", "opencv", "anipose")]
    if "ratios" in r:
        q = r["ratios"]
        lines.append(f"ours / aniposelib: throughput x{q['throughput_ours_over_anipose']:.0f}, median error "
                     f"x{q['median_error_ours_over_anipose']:.2f}, >30 mm {q['over_30mm_ours_minus_anipose_points']:+.2f} "
                     f"points; target (>= {r['target_speedup']:g}x at equal or lower error) "
                     f"{'met' if r['target_met'] else 'NOT met'}")
    q = r["ratios_opencv"]
    lines.append(f"ours / OpenCV two-best-views ({r['opencv_baseline']}): throughput x{q['throughput_ours_over_opencv']:.2f}, "
                 f"median error x{q['median_error_ours_over_opencv']:.2f}")
    return "\n".join(lines)
