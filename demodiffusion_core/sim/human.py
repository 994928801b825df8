"""Synthetic human hand demonstrations (issue 3, item 4).

A kinematic right hand performs a task's scripted expert plan at a person's pace, and
is "captured" as 21 keypoints with tracking noise, glitches and dropouts. The result
is a `HandTrajectory` like the authors' release demos, plus the ground truth it was
made from, so that every difference between human and robot is a documented,
reportable parameter (`HumanDemoParams`) and none is hidden in the code.

Pipeline of `synthesize_demo`:

1. `TaskEnv(task, layout)` is reset and `task.expert_plan(env)` gives the robot's TCP
   keyframes, from the robot's ready pose.
2. Human timing: every segment lasts at least what the robot plan gives it, and long
   enough that a minimum-jerk move peaks at the human's wrist speed
   (`peak_speed_m_s`, `peak_angular_speed_rad_s`); durations are divided by `speed`
   and rounded to whole frames. The hand rests `start_hold_s` before and
   `end_hold_s` after. An optional smooth monotone time warp (`warp_amplitude`)
   makes the pace uneven within the demo, as a person's is.
3. Grasp geometry: the human holds objects at a grasp point `g` in the hand frame,
   `wrist_back` metres in front of the wrist along the approach axis plus a lateral
   offset; the hand frame is the TCP target rotated by a small offset (both plus a
   per-demo random jitter). Wrist pose W = T_tcp @ [R_off, 0; 0, 1] shifted so that
   W @ g = the TCP target position.
4. Finger flexion: the gripper closing (1 = closed) maps linearly to an aperture
   |thumb tip - mean finger tip| between `open_aperture_m` (times the hand's scale)
   and `grasp_aperture_m` (object-size independent), reached with a minimum-jerk
   finger motion lasting `finger_motion_s` from the moment the robot would command
   the gripper.
5. `hand_keypoints` builds the 21 keypoints for each wrist pose and aperture.
6. Capture: Gaussian noise (`noise_sigma_m`, time-correlated), glitch bursts
   (`glitch_rate_hz`), keypoint and whole-frame dropouts (NaN, invalid).

Construction of the hand (`hand_keypoints`): the anatomical hand (palm, thumb and four
fingers with MCP/PIP/DIP flexion, thumb opposing) is built in its own frame with one
closure variable c in [0, 1] found by root finding so that |B - C| equals the aperture
exactly; the whole hand is then placed rigidly so that the retargeting frame of
DESIGN.md section 2 (A wrist, B thumb tip, C mean of tips 8, 12, 16, 20) *is* the
given wrist pose: retargeting the hand returns rotation = wrist_pose's rotation and
A = wrist_pose's translation (the fixed offset is the identity). Bone lengths are
exactly the shape's. Only the right hand is modelled.

Units: metres, radians, seconds; world = robot base frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation, Slerp

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.retarget.gripper import finger_points, gripper_frames
from demodiffusion_core.sim.expert import min_jerk
from demodiffusion_core.sim.task import Keyframe, Layout, Task, TaskEnv
from demodiffusion_core.types import NUM_KEYPOINTS, HandTrajectory

FINGERS = ("thumb", "index", "middle", "ring", "pinky")
#: Keypoint indices of each finger's chain, from the wrist (0) to the tip.
CHAINS = tuple((0, 4 * f + 1, 4 * f + 2, 4 * f + 3, 4 * f + 4) for f in range(5))

# --------------------------------------------------------------------------- shape

#: Typical adult bone lengths (metres), keypoint to keypoint, per finger (thumb,
#: index, middle, ring, pinky) and segment (wrist->1st, 1st->2nd, 2nd->3rd,
#: 3rd->tip). Segment 0 is the metacarpal (wrist to MCP; for the thumb wrist to CMC).
#: Values: rounded medians of the authors' release demo (closelaptop_traj0, a
#: MANO-style tracker, frames without tracking glitches: per-bone MAD 1-3 mm),
#: checked against hand anthropometry (Buryanov & Kotiuk 2010 phalanx lengths:
#: index 40/22/16 mm, middle 45/26/17, ring 41/26/17, little 33/18/15 bone lengths,
#: plus 5-8 mm soft tissue at the tip; keypoint regressors place joint centres so that
#: proximal phalanges come out 5-10 mm shorter than the bones).
DEFAULT_BONES: tuple[tuple[float, float, float, float], ...] = (
    (0.038, 0.034, 0.029, 0.035),   # thumb: wrist-CMC, metacarpal, proximal, distal+tip
    (0.086, 0.036, 0.023, 0.025),   # index
    (0.089, 0.036, 0.025, 0.025),   # middle
    (0.082, 0.033, 0.025, 0.024),   # ring
    (0.078, 0.025, 0.019, 0.021),   # pinky
)

#: Directions (in the anatomical frame, see `_anatomical_keypoints`) from the wrist to
#: the thumb CMC and the four MCP joints: medians of the release demo.
_BASE_DIRS = np.array([
    [0.0226, 0.0255, 0.0160],
    [0.0824, 0.0233, 0.0052],
    [0.0894, 0.0000, 0.0000],
    [0.0777, -0.0238, 0.0008],
    [0.0656, -0.0412, 0.0052],
])
_BASE_DIRS = _BASE_DIRS / np.linalg.norm(_BASE_DIRS, axis=1, keepdims=True)


@dataclass(frozen=True)
class HandShape:
    """Bone lengths of one person's hand.

    Attributes:
        bones: 5 fingers (thumb, index, middle, ring, pinky) x 4 segments, metres,
            for a hand of scale 1 (see `DEFAULT_BONES` for the order and sources).
        scale: overall size factor (1 = the typical adult hand); every bone is
            multiplied by it.
    """

    bones: tuple[tuple[float, float, float, float], ...] = DEFAULT_BONES
    scale: float = 1.0

    def __post_init__(self) -> None:
        arr = np.asarray(self.bones, dtype=np.float64)
        if arr.shape != (5, 4) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ValidationError(f"bones: {self.bones!r}, expected 5 x 4 positive lengths in metres")
        if not (np.isfinite(self.scale) and 0.5 <= self.scale <= 1.5):
            raise ValidationError(f"scale: {self.scale!r}, expected a factor in [0.5, 1.5]")
        object.__setattr__(self, "bones", tuple(tuple(float(v) for v in row) for row in arr))
        object.__setattr__(self, "scale", float(self.scale))

    def bone_lengths(self) -> np.ndarray:
        """(5, 4) metres: the scaled bone lengths."""
        return np.asarray(self.bones) * self.scale


#: Spread of adult hand length: about 6% (standard deviation over mean, men and
#: women pooled; hand length ~18.9 +- 1.1 cm in adult anthropometric surveys).
HAND_SCALE_SD = 0.06
#: Individual bone proportions vary a few percent around the typical hand.
BONE_PROPORTION_SD = 0.03


def sample_hand_shape(rng: np.random.Generator) -> HandShape:
    """A random adult hand: scale ~ N(1, 0.06) clipped to [0.85, 1.15], each bone
    times ~N(1, 0.03) clipped to [0.92, 1.08]."""
    scale = float(np.clip(rng.normal(1.0, HAND_SCALE_SD), 0.85, 1.15))
    prop = np.clip(rng.normal(1.0, BONE_PROPORTION_SD, (5, 4)), 0.92, 1.08)
    bones = np.asarray(DEFAULT_BONES) * prop
    return HandShape(tuple(tuple(row) for row in bones), scale)


# ------------------------------------------------------------------------ flexion


@dataclass(frozen=True)
class FingerFlexion:
    """Joint angles of the hand between its open (c = 0) and closed (c = 1) postures.

    Every joint angle is interpolated linearly in the closure c; `hand_keypoints`
    finds the c that gives the requested aperture. Finger angles are flexion towards
    the palm (radians, 0 = straight along the metacarpal); the distal joint follows
    the usual DIP ~ 2/3 PIP coupling unless set otherwise.

    Attributes:
        mcp_open, mcp_closed: finger MCP flexion (rad); relaxed open hand ~0.3.
        pip_open, pip_closed: finger PIP flexion (rad).
        dip_ratio: DIP flexion as a fraction of PIP flexion.
        finger_yaw: (4,) rad, in-palm direction of index..pinky relative to their
            metacarpal (negative = towards the little finger; fingers converge).
        thumb_abduction_open, thumb_abduction_closed: rad, rotation of the thumb
            out of the palm plane towards the palm side (opposition).
        thumb_flex_open, thumb_flex_closed: rad, flexion of each of the thumb's MCP and
            IP joints towards the fingers.
        thumb_spread_open, thumb_spread_closed: rad, direction of the thumb metacarpal
            in the palm plane before abduction, from the forward axis towards the
            radial side.
    """

    mcp_open: float = 0.20
    mcp_closed: float = 1.00
    pip_open: float = 0.20
    pip_closed: float = 0.90
    dip_ratio: float = 2.0 / 3.0
    finger_yaw: tuple[float, float, float, float] = (-0.10, -0.06, -0.02, 0.02)
    thumb_abduction_open: float = 0.35
    thumb_abduction_closed: float = 0.70
    thumb_flex_open: float = 0.0
    thumb_flex_closed: float = 0.80
    thumb_spread_open: float = 0.75
    thumb_spread_closed: float = 0.45

    def __post_init__(self) -> None:
        for name in ("mcp_open", "mcp_closed", "pip_open", "pip_closed", "dip_ratio",
                     "thumb_abduction_open", "thumb_abduction_closed", "thumb_flex_open", "thumb_flex_closed",
                     "thumb_spread_open", "thumb_spread_closed"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValidationError(f"{name}: {value!r}, expected a finite angle")
        if len(self.finger_yaw) != 4:
            raise ValidationError(f"finger_yaw: {self.finger_yaw!r}, expected 4 angles")
        object.__setattr__(self, "finger_yaw", tuple(float(v) for v in self.finger_yaw))


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(axis) * angle).as_matrix()


def _anatomical_keypoints(c: float, shape: HandShape, flexion: FingerFlexion) -> np.ndarray:
    """(21, 3) keypoints of the hand at closure c in its anatomical frame.

    Anatomical frame: origin at the wrist, axis 0 forward (wrist -> middle MCP),
    axis 1 radial (towards the thumb), axis 2 palmar (the side the fingers curl to).
    """
    bones = shape.bone_lengths()
    fwd, rad, palm = np.eye(3)
    kp = np.zeros((NUM_KEYPOINTS, 3))
    lerp = lambda a, b: a + c * (b - a)  # noqa: E731
    # Four fingers: planar flexion chains in the plane of their direction and the palm normal.
    mcp, pip = lerp(flexion.mcp_open, flexion.mcp_closed), lerp(flexion.pip_open, flexion.pip_closed)
    angles = np.cumsum([mcp, pip, flexion.dip_ratio * pip])
    for f in range(1, 5):
        base = bones[f, 0] * _BASE_DIRS[f]
        yaw = flexion.finger_yaw[f - 1]
        d0 = np.cos(yaw) * fwd + np.sin(yaw) * rad
        pts = [base]
        for seg in range(3):
            direction = np.cos(angles[seg]) * d0 + np.sin(angles[seg]) * palm
            pts.append(pts[-1] + bones[f, seg + 1] * direction)
        kp[list(CHAINS[f][1:])] = pts
    # Thumb: CMC fixed on the palm; the metacarpal rotates out of the palm plane
    # (abduction/opposition) and the MCP and IP joints flex towards the fingers.
    cmc = bones[0, 0] * _BASE_DIRS[0]
    abd = lerp(flexion.thumb_abduction_open, flexion.thumb_abduction_closed)
    spread = lerp(flexion.thumb_spread_open, flexion.thumb_spread_closed)
    t_flat = np.array([np.cos(spread), np.sin(spread), 0.0])      # forward-radial in the palm plane
    axis = np.cross(t_flat, palm)                                  # rotates t_flat towards palmar
    t0 = _axis_angle(axis / np.linalg.norm(axis), abd) @ t_flat   # opposed thumb metacarpal
    # Thumb flexion plane: t0 and the direction towards the fingers (ulnar), orthogonal to t0.
    toward = -rad + 0.3 * palm
    n_t = toward - (toward @ t0) * t0
    n_t /= np.linalg.norm(n_t)
    flex = lerp(flexion.thumb_flex_open, flexion.thumb_flex_closed)
    pts = [cmc]
    for seg, ang in enumerate((0.0, flex, 2 * flex)):
        direction = np.cos(ang) * t0 + np.sin(ang) * n_t
        pts.append(pts[-1] + bones[0, seg + 1] * direction)
    kp[list(CHAINS[0][1:])] = pts
    return kp


def _aperture(kp: np.ndarray) -> float:
    _, B, C = finger_points(kp[None], "all-fingers")
    return float(np.linalg.norm(B[0] - C[0]))


#: Closure values sampled to bracket the root of |B - C|(c) = aperture.
_CLOSURE_GRID = np.linspace(0.0, 1.0, 65)


def _aperture_curve(shape: HandShape, flexion: FingerFlexion) -> np.ndarray:
    return np.array([_aperture(_anatomical_keypoints(c, shape, flexion)) for c in _CLOSURE_GRID])


def aperture_range(shape: HandShape, flexion: FingerFlexion | None = None) -> tuple[float, float]:
    """(smallest, largest) aperture |B - C| the hand can make, metres (largest = the
    open posture; smallest over the closing motion)."""
    curve = _aperture_curve(shape, flexion or FingerFlexion())
    return float(curve.min()), float(curve[0])


def _closure_for(aperture_m: float, shape: HandShape, flexion: FingerFlexion) -> float:
    """The smallest closure c with |B - C| = aperture_m (the first crossing as the
    hand closes, so the mapping is continuous even if the very end is not monotone)."""
    curve = _aperture_curve(shape, flexion)
    if not curve.min() <= aperture_m <= curve[0]:
        raise ValidationError(
            f"aperture_m: {aperture_m:.4f} m, expected within this hand's range "
            f"[{curve.min():.4f}, {curve[0]:.4f}] m"
        )
    if aperture_m == curve[0]:
        return 0.0
    i = int(np.argmax(curve <= aperture_m))
    lo, hi = _CLOSURE_GRID[i - 1], _CLOSURE_GRID[i]
    f = lambda c: _aperture(_anatomical_keypoints(c, shape, flexion)) - aperture_m  # noqa: E731
    if f(hi) == 0.0:
        return float(hi)
    return float(brentq(f, lo, hi, xtol=1e-13))


def canonical_hand(aperture_m: float, shape: HandShape, flexion: FingerFlexion | None = None) -> np.ndarray:
    """(21, 3) keypoints with aperture |B - C| = aperture_m, in the retargeting frame.

    The wrist is at the origin and the retargeting formula gives the identity
    rotation for these keypoints.
    """
    flexion = flexion or FingerFlexion()
    kp = _anatomical_keypoints(_closure_for(float(aperture_m), shape, flexion), shape, flexion)
    A, B, C = finger_points(kp[None], "all-fingers")
    R, ok = gripper_frames(A, B, C)
    if not ok[0]:
        raise ValidationError("flexion: the hand's wrist, thumb tip and finger tips are collinear")
    return kp @ R[0]  # rows: R^T @ p


def hand_keypoints(
    wrist_pose: np.ndarray, aperture_m: float, shape: HandShape | None = None, flexion: FingerFlexion | None = None
) -> np.ndarray:
    """The 21 keypoints of a right hand at a wrist pose with a given aperture.

    Args:
        wrist_pose: (4, 4) pose of the hand's retargeting frame (z approach, x normal
            of the wrist/thumb-tip/finger-tips plane, y from the finger tips towards the
            thumb tip), origin = wrist.
        aperture_m: |thumb tip - mean of the other four tips|, metres.
        shape: bone lengths (default: the typical adult hand).
        flexion: the open and closed postures (default `FingerFlexion()`).

    Returns:
        (21, 3) metres in the frame of wrist_pose's parent. Retargeting them (all-fingers
        variant, no tool offset) gives exactly wrist_pose and opening aperture_m.

    Raises:
        ValidationError: a bad pose, or an aperture this hand cannot make.
    """
    T = np.asarray(wrist_pose, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValidationError(f"wrist_pose: shape {T.shape}, expected a finite (4, 4) pose")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValidationError("wrist_pose: rotation part is not a rotation matrix")
    local = canonical_hand(aperture_m, shape or HandShape(), flexion)
    return local @ R.T + T[:3, 3]


# ------------------------------------------------------------------------- params


@dataclass(frozen=True)
class HumanDemoParams:
    """Every difference between the synthetic human and the robot, with its units.

    Defaults are honest human-like values (sources in the comments), not tuned for any
    method. `clean()` switches off all capture imperfections and random jitters.

    Grasp geometry (hand frame = retargeting frame: z approach, x normal of the plane
    of wrist, thumb tip and finger tips, y from the finger tips towards the thumb):
        wrist_back: metres from the wrist keypoint to the grasp point along the
            approach axis. Default 0.12: the pinch point (B + C) / 2 of the typical
            hand at the 4 cm grasp aperture is 0.121 m in front of the wrist (the
            release demo's open hand: median 0.128 m), and a person holds a small
            object between the finger pads, as the Panda's TCP sits between its pads.
        lateral_offset: (x, y) metres of the grasp point off the approach axis
            (x along the palm normal, y towards the thumb). Default 0: no bias.
        rotation_offset: (3,) rotation vector, radians, of the human hand frame
            relative to the robot's TCP target, about the grasp point. Default 0.
        grasp_jitter_m: standard deviation (m, per axis) of a per-demo random shift
            of the grasp point: a person does not grasp at the robot's exact point.
            Default 0.005 (a guess: half a finger width).
        rotation_jitter_rad: standard deviation (rad, per axis) of a per-demo random
            hand rotation offset. Default 0.05 (~3 deg per axis, ~5 deg in total on
            average): a guess, no measured data here; people do not hold their hand
            at the robot's exact orientation.
    Timing:
        rate_hz: capture rate (the release demos: 15 Hz).
        peak_speed_m_s: peak wrist speed of a minimum-jerk move; segments are
            lengthened until they respect it. Default 0.15: the release demo's
            retargeted (zero-phase filtered) speed outside its glitch has median
            0.055, 90th percentile 0.077 and 99th 0.19 m/s; people recording
            demonstrations move deliberately (free reaching peaks at 0.5-1 m/s).
        peak_angular_speed_rad_s: same for the hand rotation (default 1.0 rad/s; the
            release demo: 90th percentile 0.54, 99th 1.3 rad/s).
        min_segment_s: shortest human move, seconds (default 0.4).
        speed: pace multiplier; durations are divided by it (default 1).
        warp_amplitude: amplitude of a smooth monotone time warp, in [0, 0.9]: the
            local pace varies by up to this fraction (default 0.1; 0 = none).
        start_hold_s, end_hold_s: seconds the hand rests before and after the task
            (default 0.5 each).
    Fingers:
        open_aperture_m: |B - C| of the open hand of scale 1, metres; it scales with
            the hand (default 0.10; the release demo's open hand is 0.08-0.12 m,
            median 0.097).
        grasp_aperture_m: |B - C| when grasping, object-size independent (default
            0.04: a pinch/power grasp of a 3-5 cm object). A closing g in [0, 1] maps
            to open + g (grasp - open).
        finger_motion_s: seconds the fingers take to close or open (minimum-jerk),
            starting when the robot would command the gripper (default 0.4; human
            grasp closure takes 0.3-0.5 s). 0 = instantaneous.
        flexion: the hand's open and closed postures.
        shape: the hand; None draws one per demo with `sample_hand_shape`.
    Capture (tracking):
        noise_sigma_m: Gaussian keypoint noise per axis, metres, independent between
            keypoints and axes (default 0.003: outside its glitch the release demo's
            bone lengths have a standard deviation of 3-7 mm, MAD 1-3 mm, i.e.
            2-5 mm per keypoint).
        noise_correlation_s: time constant of the noise, seconds: a first-order
            autoregressive process with stationary standard deviation noise_sigma_m
            (0 = white). Default 0.5: the release demo's typical frame-to-frame
            jitter is small (robust std of keypoint second differences 1.0-1.5 mm,
            motion included), which white 3 mm noise (7 mm) contradicts; 3 mm with
            0.5 s gives 2.2 mm. Its large, short-lived errors are heavy-tailed jumps,
            modelled by the glitches below.
        glitch_rate_hz: expected tracking-glitch bursts per second (default 0.05:
            the release demo has one burst, about 2.7 s long with ~2-3 cm errors, in
            18.8 s).
        glitch_duration_s: (min, max) seconds of a burst, uniform (default (0.5, 3.0)).
        glitch_sigma_m: standard deviation of the keypoint error during a burst, per
            axis, metres (default 0.015).
        dropout_prob: probability that a keypoint is missing in a frame (NaN,
            invalid), independently (default 0.005).
        frame_dropout_prob: probability that a whole frame is missing (hand not
            detected; default 0.01). The release demo itself has no missing frames.
    """

    wrist_back: float = 0.12
    lateral_offset: tuple[float, float] = (0.0, 0.0)
    rotation_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    grasp_jitter_m: float = 0.005
    rotation_jitter_rad: float = 0.05
    rate_hz: float = 15.0
    peak_speed_m_s: float = 0.15
    peak_angular_speed_rad_s: float = 1.0
    min_segment_s: float = 0.4
    speed: float = 1.0
    warp_amplitude: float = 0.1
    start_hold_s: float = 0.5
    end_hold_s: float = 0.5
    open_aperture_m: float = 0.10
    grasp_aperture_m: float = 0.04
    finger_motion_s: float = 0.4
    flexion: FingerFlexion = field(default_factory=FingerFlexion)
    shape: HandShape | None = None
    noise_sigma_m: float = 0.003
    noise_correlation_s: float = 0.5
    glitch_rate_hz: float = 0.05
    glitch_duration_s: tuple[float, float] = (0.5, 3.0)
    glitch_sigma_m: float = 0.015
    dropout_prob: float = 0.005
    frame_dropout_prob: float = 0.01

    def __post_init__(self) -> None:
        def nonneg(name: str) -> None:
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValidationError(f"{name}: {v!r}, expected a number >= 0")

        def positive(name: str) -> None:
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValidationError(f"{name}: {v!r}, expected a number > 0")

        for name in ("wrist_back", "grasp_jitter_m", "rotation_jitter_rad", "min_segment_s", "start_hold_s",
                     "end_hold_s", "finger_motion_s", "noise_sigma_m", "noise_correlation_s", "glitch_rate_hz",
                     "glitch_sigma_m"):
            nonneg(name)
        for name in ("rate_hz", "peak_speed_m_s", "peak_angular_speed_rad_s", "speed",
                     "open_aperture_m", "grasp_aperture_m"):
            positive(name)
        for name in ("dropout_prob", "frame_dropout_prob"):
            v = getattr(self, name)
            if not (0.0 <= v < 1.0):
                raise ValidationError(f"{name}: {v!r}, expected a probability in [0, 1)")
        if not 0.0 <= self.warp_amplitude <= 0.9:
            raise ValidationError(f"warp_amplitude: {self.warp_amplitude!r}, expected a fraction in [0, 0.9]")
        if self.grasp_aperture_m > self.open_aperture_m:
            raise ValidationError(
                f"grasp_aperture_m: {self.grasp_aperture_m}, expected at most open_aperture_m ({self.open_aperture_m})"
            )
        lat = np.asarray(self.lateral_offset, dtype=np.float64)
        rot = np.asarray(self.rotation_offset, dtype=np.float64)
        if lat.shape != (2,) or not np.all(np.isfinite(lat)):
            raise ValidationError(f"lateral_offset: {self.lateral_offset!r}, expected (x, y) metres")
        if rot.shape != (3,) or not np.all(np.isfinite(rot)):
            raise ValidationError(f"rotation_offset: {self.rotation_offset!r}, expected a (3,) rotation vector")
        lo, hi = self.glitch_duration_s
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise ValidationError(f"glitch_duration_s: {self.glitch_duration_s!r}, expected 0 < min <= max seconds")
        object.__setattr__(self, "lateral_offset", tuple(float(v) for v in lat))
        object.__setattr__(self, "rotation_offset", tuple(float(v) for v in rot))
        object.__setattr__(self, "glitch_duration_s", (float(lo), float(hi)))

    def clean(self) -> "HumanDemoParams":
        """The same human with perfect capture: no noise, glitches, dropouts, time
        warp or per-demo grasp jitter (the fixed grasp geometry and pace remain)."""
        return replace(self, noise_sigma_m=0.0, glitch_rate_hz=0.0, dropout_prob=0.0, frame_dropout_prob=0.0,
                       warp_amplitude=0.0, grasp_jitter_m=0.0, rotation_jitter_rad=0.0)

    def grasp_point(self) -> np.ndarray:
        """(3,) metres: the nominal grasp point in the hand frame."""
        return np.array([self.lateral_offset[0], self.lateral_offset[1], self.wrist_back])


def retarget_tool_offset(params: HumanDemoParams) -> np.ndarray:
    """(3,) the `RetargetParams.tool_offset` that maps the human wrist to the nominal
    grasp point, so that retargeting puts the TCP where the human grasps.

    With no per-demo jitter and no rotation offset, retargeting a clean demo with this
    offset recovers the robot plan; the random jitter (`HumanDemo.grasp_point`) is
    what a user cannot know.
    """
    return params.grasp_point()


# --------------------------------------------------------------------------- demo


@dataclass(frozen=True, eq=False)
class HumanDemo:
    """A synthetic human demonstration and the ground truth it was made from.

    Attributes:
        hand: the captured hand (T frames at params.rate_hz), with noise and dropouts.
        layout: the scene it was recorded in.
        params: the human/capture parameters.
        task_name: the task's name.
        shape: the hand shape used.
        keyframes: the plan re-timed at human pace (hold segments included), from
            `start_pose`; `densify(start_pose, 0, keyframes, rate_hz)` gives the
            un-warped TCP targets of frames 1..T-1.
        start_pose: (4, 4) the robot's TCP pose the plan starts from (frame 0).
        tcp_poses: (T, 4, 4) the TCP target the human's grasp point follows at each
            captured frame (after the time warp).
        gripper: (T,) the plan's gripper closing at each frame (step signal).
        aperture: (T,) the hand's true aperture |B - C| at each frame, metres.
        wrist_poses: (T, 4, 4) true human wrist poses (retargeting frame).
        clean_keypoints: (T, 21, 3) keypoints before capture noise and dropouts.
        grasp_point: (3,) the grasp point in the hand frame used in this demo
            (nominal plus jitter), metres.
        rotation_offset: (3, 3) hand frame relative to the TCP target in this demo.
        warped_time: (T,) the plan time (s) shown at each frame.
    """

    hand: HandTrajectory
    layout: Layout
    params: HumanDemoParams
    task_name: str
    shape: HandShape
    keyframes: tuple[Keyframe, ...]
    start_pose: np.ndarray
    tcp_poses: np.ndarray
    gripper: np.ndarray
    aperture: np.ndarray
    wrist_poses: np.ndarray
    clean_keypoints: np.ndarray
    grasp_point: np.ndarray
    rotation_offset: np.ndarray
    warped_time: np.ndarray

    @property
    def num_frames(self) -> int:
        return self.hand.num_frames

    @property
    def duration_s(self) -> float:
        return float(self.hand.timestamps[-1])

    def to_dict(self) -> dict:
        """JSON-ready description (for a demo's sidecar): task, scene, human and
        capture parameters, the hand shape and this demo's grasp geometry."""
        from dataclasses import asdict

        from demodiffusion_core.sim.task import layout_to_dict

        return {
            "task": self.task_name,
            "layout": layout_to_dict(self.layout),
            "rate_hz": self.hand.rate_hz,
            "frames": self.num_frames,
            "handedness": self.hand.handedness,
            "params": asdict(self.params),
            "shape": asdict(self.shape),
            "grasp_point_m": [float(v) for v in self.grasp_point],
            "rotation_offset_rotvec": [float(v) for v in Rotation.from_matrix(self.rotation_offset).as_rotvec()],
            "retarget_tool_offset_m": [float(v) for v in retarget_tool_offset(self.params)],
        }


def _rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.linalg.norm(Rotation.from_matrix(Ra.T @ Rb).as_rotvec()))


def human_timing(
    start_pose: np.ndarray, keyframes: Sequence[Keyframe], params: HumanDemoParams, start_gripper: float = 0.0
) -> list[Keyframe]:
    """The keyframes re-timed at human pace, with rest holds at both ends.

    Each segment lasts max(robot duration, 1.875 d / v_peak, 1.875 angle / w_peak,
    min_segment_s) / speed (1.875 = peak over mean speed of a minimum-jerk move),
    rounded up to whole frames.
    """
    dt = 1.0 / params.rate_hz
    out: list[Keyframe] = []
    prev = np.asarray(start_pose, dtype=np.float64)

    def frames(seconds: float) -> float:
        return max(1, int(np.ceil(seconds / dt - 1e-9))) * dt

    if params.start_hold_s > 0:
        out.append(Keyframe(prev, start_gripper, frames(params.start_hold_s)))
    for kf in keyframes:
        dist = float(np.linalg.norm(kf.tcp_pose[:3, 3] - prev[:3, 3]))
        ang = _rotation_angle(prev[:3, :3], kf.tcp_pose[:3, :3])
        seconds = max(kf.duration, 1.875 * dist / params.peak_speed_m_s,
                      1.875 * ang / params.peak_angular_speed_rad_s, params.min_segment_s) / params.speed
        out.append(Keyframe(kf.tcp_pose, kf.gripper, frames(seconds)))
        prev = kf.tcp_pose
    if params.end_hold_s > 0 and out:
        out.append(Keyframe(prev, out[-1].gripper, frames(params.end_hold_s)))
    return out


class _PlanCurve:
    """The re-timed plan as a function of continuous time (the law `densify` samples)."""

    def __init__(self, start_pose: np.ndarray, start_gripper: float, keyframes: Sequence[Keyframe]) -> None:
        self.poses = [np.asarray(start_pose, dtype=np.float64)] + [kf.tcp_pose for kf in keyframes]
        self.grips = [float(start_gripper)] + [kf.gripper for kf in keyframes]
        self.ends = np.concatenate([[0.0], np.cumsum([kf.duration for kf in keyframes])])
        self.total = float(self.ends[-1])

    def segment(self, t: np.ndarray) -> np.ndarray:
        """Index i (1-based keyframe) of the segment (ends[i-1], ends[i]] holding t; 0 at t <= 0."""
        return np.clip(np.searchsorted(self.ends, t - 1e-9, side="left"), 0, len(self.ends) - 1)

    def pose(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        seg = self.segment(t)
        out = np.tile(np.eye(4), (len(t), 1, 1))
        for k, (tk, i) in enumerate(zip(t, seg)):
            if i == 0:
                out[k] = self.poses[0]
                continue
            a, b = self.poses[i - 1], self.poses[i]
            s = float(min_jerk(np.array([(tk - self.ends[i - 1]) / (self.ends[i] - self.ends[i - 1])]))[0])
            rot = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]])))([s])
            out[k, :3, :3] = rot.as_matrix()[0]
            out[k, :3, 3] = a[:3, 3] + s * (b[:3, 3] - a[:3, 3])
        return out

    def gripper(self, t: np.ndarray) -> np.ndarray:
        return np.asarray(self.grips)[self.segment(np.asarray(t, dtype=np.float64))]

    def aperture(self, t: np.ndarray, open_m: float, grasp_m: float, motion_s: float) -> np.ndarray:
        """Finger aperture: minimum-jerk transitions starting at each gripper change."""
        t = np.asarray(t, dtype=np.float64)
        to_ap = lambda g: open_m + g * (grasp_m - open_m)  # noqa: E731
        ap = np.full(len(t), to_ap(self.grips[0]))
        for i in range(1, len(self.grips)):
            delta = to_ap(self.grips[i]) - to_ap(self.grips[i - 1])
            if delta == 0.0:
                continue
            t0 = self.ends[i - 1]
            if motion_s <= 0:
                ap += delta * (t > t0 + 1e-9)
            else:
                ap += delta * min_jerk((t - t0) / motion_s)
        return ap


def _time_warp(n: int, rate_hz: float, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """(n,) plan time for each captured frame: a smooth monotone map of [0, T] onto
    itself, u + sum_j a_j sin(j pi u) / (j pi) with sum |a_j| <= amplitude < 1."""
    t = np.arange(n) / rate_hz
    coeffs = rng.uniform(-1.0, 1.0, 3)
    if amplitude <= 0 or n < 2:
        return t
    coeffs *= amplitude / max(np.abs(coeffs).sum(), 1e-12)
    total = t[-1]
    u = t / total
    j = np.arange(1, 4)
    g = u + (coeffs[None] * np.sin(np.pi * j[None] * u[:, None]) / (np.pi * j[None])).sum(axis=1)
    return np.clip(g, 0.0, 1.0) * total


def _tracking_noise(shape: tuple[int, ...], params: HumanDemoParams, rng: np.random.Generator) -> np.ndarray:
    """AR(1) Gaussian noise along axis 0 with stationary std noise_sigma_m and time
    constant noise_correlation_s (white when 0)."""
    white = rng.normal(0.0, 1.0, shape)
    if params.noise_correlation_s <= 0:
        return white * params.noise_sigma_m
    phi = float(np.exp(-1.0 / (params.rate_hz * params.noise_correlation_s)))
    out = np.empty(shape)
    out[0] = white[0]
    gain = np.sqrt(1.0 - phi**2)
    for t in range(1, shape[0]):
        out[t] = phi * out[t - 1] + gain * white[t]
    return out * params.noise_sigma_m


def _glitch_mask(n: int, rate_hz: float, params: HumanDemoParams, rng: np.random.Generator) -> np.ndarray:
    """(n,) bool frames inside a tracking-glitch burst (Poisson starts)."""
    mask = np.zeros(n, dtype=bool)
    starts = rng.random(n) < params.glitch_rate_hz / rate_hz
    lengths = rng.uniform(*params.glitch_duration_s, n)
    for i in np.flatnonzero(starts):
        mask[i : i + max(1, int(round(lengths[i] * rate_hz)))] = True
    return mask


def synthesize_demo(
    task: Task, params: HumanDemoParams | None = None, rng: np.random.Generator | None = None,
    layout: Layout | None = None,
) -> HumanDemo:
    """A synthetic human performing `task` in `layout` (default: its nominal scene).

    Args:
        task: any Task; its scripted expert plan is what the human does.
        params: the human and capture model (default `HumanDemoParams()`).
        rng: the only source of randomness (default seed 0); same seed, same demo.
        layout: the scene; default `task.nominal_layout()`.

    Returns:
        The demo: the captured `HandTrajectory` and its ground truth.

    Raises:
        ValidationError: the plan is empty, or an aperture the hand cannot make.
    """
    params = params or HumanDemoParams()
    rng = rng if rng is not None else np.random.default_rng(0)
    layout = layout or task.nominal_layout()
    env = TaskEnv(task, layout)
    try:
        obs = env.reset()
        start_pose = np.array(obs.robot.tcp_pose)
        start_gripper = float(np.clip(1.0 - obs.robot.gripper_opening, 0.0, 1.0))
        plan = list(task.expert_plan(env))
    finally:
        env.close()
    if not plan:
        raise ValidationError(f"task {task.name!r}: the expert plan is empty; expected at least one keyframe")

    # Random draws, in a fixed order.
    shape = params.shape if params.shape is not None else sample_hand_shape(rng)
    grasp_point = params.grasp_point() + rng.normal(0.0, 1.0, 3) * params.grasp_jitter_m
    rot_off = Rotation.from_rotvec(
        np.asarray(params.rotation_offset) + rng.normal(0.0, 1.0, 3) * params.rotation_jitter_rad
    ).as_matrix()

    keyframes = human_timing(start_pose, plan, params, start_gripper)
    curve = _PlanCurve(start_pose, start_gripper, keyframes)
    n = int(round(curve.total * params.rate_hz)) + 1
    tau = _time_warp(n, params.rate_hz, params.warp_amplitude, rng)

    tcp = curve.pose(tau)
    grip = curve.gripper(tau)
    open_m = params.open_aperture_m * shape.scale
    aperture = curve.aperture(tau, open_m, min(params.grasp_aperture_m, open_m), params.finger_motion_s)
    wrist = tcp.copy()
    wrist[:, :3, :3] = tcp[:, :3, :3] @ rot_off
    wrist[:, :3, 3] = tcp[:, :3, 3] - wrist[:, :3, :3] @ grasp_point

    # Keypoints: one canonical hand per distinct aperture (most frames share a few).
    flexion = params.flexion
    uniq, inverse = np.unique(np.round(aperture, 12), return_inverse=True)
    local = np.stack([canonical_hand(a, shape, flexion) for a in uniq])[inverse.reshape(-1)]
    clean = np.einsum("tij,tkj->tki", wrist[:, :3, :3], local) + wrist[:, None, :3, 3]

    # Capture.
    noisy = clean + _tracking_noise(clean.shape, params, rng)
    glitch = _glitch_mask(n, params.rate_hz, params, rng)
    noisy[glitch] += rng.normal(0.0, 1.0, (int(glitch.sum()), NUM_KEYPOINTS, 3)) * params.glitch_sigma_m
    valid = rng.random((n, NUM_KEYPOINTS)) >= params.dropout_prob
    valid &= (rng.random(n) >= params.frame_dropout_prob)[:, None]
    noisy[~valid] = np.nan
    hand = HandTrajectory(noisy, valid, np.arange(n) / params.rate_hz, params.rate_hz, "right")

    for arr in (tcp, grip, aperture, wrist, clean, grasp_point, rot_off, tau):
        arr.setflags(write=False)
    return HumanDemo(
        hand=hand, layout=layout, params=params, task_name=task.name, shape=shape,
        keyframes=tuple(keyframes), start_pose=start_pose, tcp_poses=tcp, gripper=grip, aperture=aperture,
        wrist_poses=wrist, clean_keypoints=clean, grasp_point=grasp_point, rotation_offset=rot_off,
        warped_time=tau,
    )
