"""Fit a task's scene to a demo: where the objects stood when the hand did the task.

An imported real demo was recorded against real objects whose poses the simulated
scene does not know. For a task whose motion pins an object down, the hand's path
tells where the object was; `fit_scene` suggests that placement, with its fit error.

close_laptop (the only task with a fit so far). While the lid closes, a point of the
hand that presses on it turns with the lid about the hinge, so the hand's contact
point runs on a circle about the hinge axis, in a plane perpendicular to it. The
laptop stands on the table (z = 0), so its hinge is horizontal at a known height
(`LaptopGeometry.hinge_local` above the table top). Unknowns: the hinge's centre
(x, y), its yaw, and the contact's distance rho from the hinge (a person can press
anywhere on the lid). Residuals per frame, metres: the contact's distance from the
hinge axis minus rho (radial), and its offset along the hinge from the hinge's centre
(lateral: the contact is taken to be in the middle of the lid, which the arc alone
cannot tell; a lid is 30 cm wide). Robust least squares (soft L1, 5 mm scale), then
frames whose residual is more than 3 times the RMS (at least 8 mm) are dropped and
the fit is repeated (three rounds): the approach and the lift are not on the arc.

The contact point is the finger pads (`human_strategies.hand_point("finger_pads")`:
the index, middle and ring tips moved to the palmar side, as the synthetic human
presses), from the hand filtered as retargeting filters it (glitch rejection, gap
filling, smoothing). Candidate frames: from the frame of the hand's farthest reach
from the robot base to the frame where the pads are lowest (the lid shut). A path
that is no lid closing is refused (`NoSceneFit`): an RMS above `MAX_RMS_M`, or a
contact that turns less than `MIN_SWEEP_DEG` about the hinge or does not end shut.

Measured (tests/sim/test_scene_fit.py): on 40 synthetic demos of laptops shifted and
turned off the nominal pose, the placement comes back within 8 mm (median; max 23 mm)
and 0.2 deg (max 1.4 deg) with the default capture noise, 1-2 mm clean
(`python -m bench.real_demo_scene --synthetic 40`).

Units: metres, radians (degrees where a field says so); world = robot base frame.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.hand.filtering import HandFilter
from demodiffusion_core.sim.human_strategies import hand_point
from demodiffusion_core.sim.scene import SceneConfig
from demodiffusion_core.sim.task import Placement
from demodiffusion_core.types import HandTrajectory

#: Fewest frames on the arc for a fit to count.
MIN_ARC_FRAMES = 10
#: A fit whose RMS error is above this is refused: the path is not a lid's arc.
MAX_RMS_M = 0.03
#: A lid closing turns the contact by at least this much about the hinge, and ends
#: with the lid at most `MAX_SHUT_DEG` open (degrees).
MIN_SWEEP_DEG = 60.0
MAX_SHUT_DEG = 25.0
#: Soft-L1 scale of the robust first pass, metres.
ROBUST_SCALE_M = 0.005
#: Frames farther off the fitted arc than this many times the RMS are dropped...
TRIM_FACTOR = 3.0
#: ...but never closer than this, metres.
TRIM_FLOOR_M = 0.008
TRIM_ROUNDS = 3


class NoSceneFit(ValidationError):
    """The task has no placement fit, or the demo's path does not allow one."""


@dataclass(frozen=True, eq=False)
class SceneFit:
    """A suggested placement of a task's objects, with how well the hand's path fits it.

    Attributes:
        task: the task name.
        placements: the fitted placements (the task's object names; pos metres, yaw rad).
        rms_mm: RMS distance of the used frames' contact points from the fitted arc, mm.
        frames_used: indices (into the demo given) of the frames the fit used.
        candidate_frames: (first, last) frame of the closing motion searched.
        details: task-specific figures (JSON-ready), e.g. the contact radius.
        method: one sentence: what was fitted to what.
    """

    task: str
    placements: tuple[Placement, ...]
    rms_mm: float
    frames_used: tuple[int, ...]
    candidate_frames: tuple[int, int]
    details: dict
    method: str

    def to_dict(self) -> dict:
        """JSON-ready: placements as {name: {"xyz": [...], "yaw_deg": ...}} and the figures."""
        return {
            "task": self.task,
            "placement": {p.name: {"xyz": [float(v) for v in p.pos], "yaw_deg": float(np.degrees(p.yaw))}
                          for p in self.placements},
            "rms_mm": self.rms_mm,
            "frames_used": list(self.frames_used),
            "candidate_frames": list(self.candidate_frames),
            "details": dict(self.details),
            "method": self.method,
        }


def _yaw_axes(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """(3,) the laptop frame's x (away from the robot at yaw 0) and y (the hinge) axes."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([c, s, 0.0]), np.array([-s, c, 0.0])


def hinge_residuals(params: np.ndarray, points: np.ndarray, hinge_z: float) -> np.ndarray:
    """(2N,) radial then lateral residuals, metres, of (N, 3) contact points for
    params (hinge x, hinge y, yaw rad, contact radius rho): see the module docstring."""
    hx, hy, yaw, rho = params
    ex, ey = _yaw_axes(yaw)
    d = np.asarray(points, dtype=np.float64) - np.array([hx, hy, hinge_z])
    radial = np.hypot(d @ ex, d[:, 2]) - rho
    return np.concatenate([radial, d @ ey])


def _closing_window(pads: np.ndarray) -> tuple[int, int]:
    """(first, last) frame of the closing motion: the hand's farthest reach from the robot
    base (over the lid) before its lowest point (the lid shut)."""
    ok = np.isfinite(pads).all(axis=1)
    if ok.sum() < MIN_ARC_FRAMES:
        raise NoSceneFit(f"the demo has {int(ok.sum())} frames with all finger tips measured; a scene fit needs at "
                         f"least {MIN_ARC_FRAMES}")
    z = np.where(ok, pads[:, 2], np.inf)
    low = int(np.flatnonzero(z <= z.min() + 0.003)[0])  # the shut lid: the first frame within 3 mm of the lowest
    before = np.flatnonzero(ok[: low + 1])
    reach = np.linalg.norm(pads[before, :2], axis=1)
    return int(before[int(np.argmax(reach))]), low


def fit_hinge(pads: np.ndarray, hinge_z: float, lid_length: float) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Fit the hinge to (T, 3) finger-pad positions (NaN where unmeasured).

    Returns:
        (hinge x, hinge y, yaw rad, rho m), the (N,) frame indices used, and the
        (first, last) candidate frames.

    Raises:
        NoSceneFit: too few frames, or no arc (RMS above `MAX_RMS_M`).
    """
    first, last = _closing_window(pads)
    frames = np.arange(first, last + 1)
    frames = frames[np.isfinite(pads[frames]).all(axis=1)]
    if len(frames) < MIN_ARC_FRAMES:
        raise NoSceneFit(f"the closing motion (frames {first}-{last}) has {len(frames)} measured frames; a scene fit "
                         f"needs at least {MIN_ARC_FRAMES} (is the lid closed in this demo?)")
    end, start = pads[last], pads[first]
    away = start[:2] - end[:2]
    yaw0 = float(np.arctan2(away[1], away[0])) if np.linalg.norm(away) > 0.02 else 0.0
    rho0 = 0.8 * lid_length
    x0 = np.array([end[0] + rho0 * np.cos(yaw0), end[1] + rho0 * np.sin(yaw0), yaw0, rho0])
    bounds = ([-np.inf, -np.inf, -np.pi, 0.2 * lid_length], [np.inf, np.inf, np.pi, lid_length + 0.03])
    x0[3] = np.clip(x0[3], bounds[0][3] + 1e-6, bounds[1][3] - 1e-6)
    used = frames
    fit = least_squares(hinge_residuals, x0, args=(pads[used], hinge_z), bounds=bounds, loss="soft_l1",
                        f_scale=ROBUST_SCALE_M)
    x = fit.x
    for _ in range(TRIM_ROUNDS):
        r = hinge_residuals(x, pads[frames], hinge_z).reshape(2, -1)
        dist = np.hypot(r[0], r[1])
        rms = float(np.sqrt(np.mean(dist[np.isin(frames, used)] ** 2)))
        keep = frames[dist <= max(TRIM_FACTOR * rms, TRIM_FLOOR_M)]
        if len(keep) < MIN_ARC_FRAMES:
            break
        used = keep
        x = least_squares(hinge_residuals, x, args=(pads[used], hinge_z), bounds=bounds).x
    return x, used, (first, last)


def arc_rms_m(params: np.ndarray, points: np.ndarray, hinge_z: float) -> float:
    """RMS distance, metres, of (N, 3) points from the fitted arc (radial and lateral together)."""
    r = hinge_residuals(params, points, hinge_z).reshape(2, -1)
    return float(np.sqrt(np.mean(r[0] ** 2 + r[1] ** 2)))


def finger_pads(hand: HandTrajectory, hand_filter: HandFilter | None = None) -> np.ndarray:
    """(T, 3) finger-pad positions of the filtered hand (NaN where a keypoint is missing)."""
    filtered, _, _ = (hand_filter or HandFilter()).clean(hand)
    kp = filtered.keypoints
    pads = np.full((len(kp), 3), np.nan)
    for t in np.flatnonzero(np.isfinite(kp).all(axis=(1, 2))):
        pads[t] = hand_point("finger_pads", kp[t])
    return pads


def fit_close_laptop(hand: HandTrajectory, hand_filter: HandFilter | None = None,
                     scene: SceneConfig | None = None) -> SceneFit:
    """The laptop's placement (x, y, yaw; on the table) that puts the finger pads'
    closing path on the arc the lid sweeps about its hinge (module docstring)."""
    from demodiffusion_core.sim.tasks.close_laptop import LAPTOP, CloseLaptop

    task = CloseLaptop()
    g = task.geometry
    table_z = (scene or SceneConfig()).table.top_z
    hinge_z = table_z + float(g.hinge_local[2])
    pads = finger_pads(hand, hand_filter)
    x, used, window = fit_hinge(pads, hinge_z, g.lid_length)
    rms = arc_rms_m(x, pads[used], hinge_z)
    if rms > MAX_RMS_M:
        raise NoSceneFit(f"the finger pads' path of frames {window[0]}-{window[1]} is {rms * 1e3:.0f} mm (RMS) off "
                         f"any lid arc; expected under {MAX_RMS_M * 1e3:.0f} mm for a hand closing a laptop")
    hx, hy, yaw, rho = (float(v) for v in x)
    yaw = float(np.arctan2(np.sin(yaw), np.cos(yaw)))
    ex, _ = _yaw_axes(yaw)
    base = np.array([hx, hy]) - float(g.hinge_local[0]) * ex[:2]  # hinge_local is (depth / 2, 0, h) in the frame
    d = pads[used] - np.array([hx, hy, hinge_z])
    angles = np.degrees(np.arctan2(d[:, 2], -(d @ ex)))  # the lid's angle at each used frame (0 shut)
    first_deg, last_deg = float(angles[0]), float(angles[-1])
    if first_deg - last_deg < MIN_SWEEP_DEG or last_deg > MAX_SHUT_DEG:
        raise NoSceneFit(f"the finger pads of frames {used[0]}-{used[-1]} turn from {first_deg:.0f} to {last_deg:.0f} "
                         f"deg about the best hinge; a hand closing a laptop turns them by at least "
                         f"{MIN_SWEEP_DEG:.0f} deg, down to a lid at most {MAX_SHUT_DEG:.0f} deg open")
    r = hinge_residuals(x, pads[used], hinge_z).reshape(2, -1)
    details = {
        "hinge_xy": [hx, hy], "hinge_z": hinge_z, "contact_radius_m": rho, "lid_length_m": g.lid_length,
        "lid_angle_first_deg": first_deg, "lid_angle_last_deg": last_deg,
        "radial_rms_mm": float(np.sqrt(np.mean(r[0] ** 2)) * 1e3), "lateral_rms_mm": float(np.sqrt(np.mean(r[1] ** 2)) * 1e3),
        # where the hand shut the lid against where the simulated shut lid's top is
        "shut_height_offset_mm": float((pads[window[1], 2] - hinge_z - g.lid_thickness / 2) * 1e3),
        "frames_candidate": int(window[1] - window[0] + 1),
    }
    method = ("least squares: the finger pads' closing path (frames used) on a circle about the laptop's hinge, "
              "the hinge horizontal at the simulated laptop's height on the table; the contact taken at the lid's "
              "middle along the hinge")
    return SceneFit(task=task.name, placements=(Placement(LAPTOP, (float(base[0]), float(base[1]), 0.0), yaw),),
                    rms_mm=rms * 1e3, frames_used=tuple(int(i) for i in used), candidate_frames=window,
                    details=details, method=method)


#: Task name -> its scene fit. Tasks missing here have none (`fit_scene` says so).
SCENE_FITS: dict[str, Callable[..., SceneFit]] = {"close_laptop": fit_close_laptop}


def fit_scene(task: str, hand: HandTrajectory, hand_filter: HandFilter | None = None) -> SceneFit:
    """The suggested placement of `task`'s objects for the demo `hand`.

    Raises:
        NoSceneFit: the task has no fit (only those in `SCENE_FITS` have one), or the
            hand's path does not allow one.
    """
    fitter = SCENE_FITS.get(task)
    if fitter is None:
        raise NoSceneFit(f"no placement fit for task {task!r}: only {', '.join(sorted(SCENE_FITS))} has one; "
                         "place its objects by hand")
    return fitter(hand, hand_filter)
