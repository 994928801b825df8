"""Kinematic human right hand: 21 keypoints from a wrist pose and an aperture.

The anatomical hand (palm, thumb and four fingers with MCP/PIP/DIP flexion, thumb
opposing) is built in its own frame (`_anatomical_keypoints`) with one closure
variable c in [0, 1], found by root finding so that the aperture |B - C| equals the
requested one exactly; the whole hand is then placed rigidly so that the retargeting
frame of DESIGN.md section 2 (A wrist, B thumb tip, C mean of tips 8, 12, 16, 20) *is*
the given wrist pose: retargeting the hand returns rotation = wrist_pose's rotation
and A = wrist_pose's translation (the fixed offset is the identity). Bone lengths are
exactly the shape's. Only the right hand is modelled.

Public API:
    HandShape: bone lengths, 5 fingers (thumb, index, middle, ring, pinky) x 4
        segments, metres, times an overall scale factor; `sample_hand_shape` draws a
        random adult hand.
    FingerFlexion: joint angles (radians) of the open (c = 0) and closed (c = 1)
        postures.
    aperture_range(shape, flexion) -> (min, max) aperture |B - C|, metres.
    canonical_hand(aperture_m, shape, flexion) -> (21, 3) keypoints in the
        retargeting frame (wrist at the origin, identity rotation).
    hand_keypoints(wrist_pose (4, 4), aperture_m, shape, flexion) -> (21, 3)
        keypoints in the frame of wrist_pose's parent.
    palm_frame_keypoints(closure, shape, flexion) -> (21, 3) keypoints in the palm
        (anatomical) frame at a finger closure in [0, 1].
    CHAINS: keypoint indices of each finger's chain (wrist 0 to tip), FINGERS their
        names (defined in `demodiffusion_core.hand.chains`, re-exported here).

Keypoint layout: 21 keypoints, 0 = wrist, then 4 per finger (thumb 1-4, index 5-8,
middle 9-12, ring 13-16, pinky 17-20), from the base to the tip.

Units: metres, radians.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.hand.chains import CHAINS, FINGERS  # noqa: F401  (re-exported: the skeleton lives in hand/)
from demodiffusion_core.retarget.gripper import finger_points, gripper_frames
from demodiffusion_core.types import NUM_KEYPOINTS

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
    axis 1 ulnar (towards the little finger), axis 2 palmar (the side the fingers
    curl to): a right-handed frame in which these keypoints are a *right* hand
    (forward x ulnar = palmar, as in the release demo's right hand). The chains are
    built with axis 1 radial and mirrored at the end (built unmirrored, the hand was
    a left hand: its fingers curled to forward x radial).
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
    kp[:, 1] *= -1.0  # radial -> ulnar: the right hand (see the docstring)
    return kp


def palm_frame_keypoints(closure: float, shape: HandShape, flexion: FingerFlexion | None = None) -> np.ndarray:
    """(21, 3) keypoints at finger closure `closure` in [0, 1] in the palm frame.

    Palm frame (the anatomical frame): origin at the wrist keypoint, x forward (wrist
    -> middle MCP), y ulnar (towards the little finger), z palmar (the side the
    fingers curl to); right-handed, and the keypoints are a right hand. The palm
    keypoints (0, 1, 5, 9, 13, 17) do not move with the closure.
    """
    if not (np.isfinite(closure) and 0.0 <= closure <= 1.0):
        raise ValidationError(f"closure: {closure!r}, expected a fraction in [0, 1]")
    return _anatomical_keypoints(float(closure), shape, flexion or FingerFlexion())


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
