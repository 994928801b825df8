"""The data types every part of DemoDiffusion Studio passes around.

Frozen dataclasses whose arrays are checked (shape, dtype, finiteness) and made
read-only on construction. Units are SI; poses are 4x4 float64 homogeneous matrices in
the robot base frame (z up). T is the number of frames, H the chunk length.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from demodiffusion_core.checks import (
    as_array,
    check_positive,
    check_timestamps,
    check_unit_interval,
    same_length,
)
from demodiffusion_core.errors import ValidationError

NUM_KEYPOINTS = 21
NUM_ARM_JOINTS = 7
ACTION_DIM = NUM_ARM_JOINTS + 1  # DROID layout: 7 joint velocities + gripper closing

Handedness = Literal["right", "left"]
Variant = Literal["all-fingers", "thumb-index"]
Smoothing = Literal["none", "ema", "zero-phase"]

VARIANTS: tuple[str, ...] = ("all-fingers", "thumb-index")
SMOOTHINGS: tuple[str, ...] = ("none", "ema", "zero-phase")


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


def _uniform_timestamps(n: int, rate_hz: float) -> np.ndarray:
    return np.arange(n, dtype=np.float64) / rate_hz


@dataclass(frozen=True, eq=False)
class HandTrajectory:
    """A tracked human hand, 21 keypoints per frame, in the robot base frame.

    Attributes:
        keypoints: (T, 21, 3) float64 metres, keypoint order 0 wrist, 1-4 thumb,
            5-8 index, 9-12 middle, 13-16 ring, 17-20 pinky (tips 4, 8, 12, 16, 20).
            Entries where `valid` is False are stored as NaN so they can never be
            mistaken for a measurement.
        valid: (T, 21) bool, True where the keypoint was measured (or gap-filled).
        timestamps: (T,) float64 seconds, strictly increasing.
        rate_hz: nominal frame rate in Hz.
        handedness: "right" or "left".
        confidence: (T, 21) float64 in [0, 1]; defaults to `valid` as 1.0 / 0.0.
    """

    keypoints: np.ndarray
    valid: np.ndarray
    timestamps: np.ndarray
    rate_hz: float
    handedness: Handedness = "right"
    confidence: np.ndarray | None = None

    def __post_init__(self) -> None:
        kp = np.array(self.keypoints, dtype=np.float64, copy=True)
        valid = as_array("valid", self.valid, (None, NUM_KEYPOINTS), bool)
        if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3):
            raise ValidationError(f"keypoints: shape {kp.shape}, expected (T, {NUM_KEYPOINTS}, 3)")
        if len(kp) == 0:
            raise ValidationError("keypoints: 0 frames, expected at least 1")
        same_length(["keypoints", "valid"], [kp, valid])
        finite = np.isfinite(kp).all(axis=-1)
        if np.any(valid & ~finite):
            t, j = np.argwhere(valid & ~finite)[0]
            raise ValidationError(
                f"keypoints: frame {t} keypoint {j} is marked valid but is not finite; "
                "expected finite values wherever valid is True"
            )
        kp[~valid] = np.nan
        kp.setflags(write=False)
        ts = as_array("timestamps", self.timestamps, (None,))
        same_length(["keypoints", "valid", "timestamps"], [kp, valid, ts])
        check_timestamps("timestamps", ts)
        if self.handedness not in ("right", "left"):
            raise ValidationError(f"handedness: {self.handedness!r}, expected 'right' or 'left'")
        if self.confidence is None:
            conf = valid.astype(np.float64)
            conf.setflags(write=False)
        else:
            conf = as_array("confidence", self.confidence, (len(kp), NUM_KEYPOINTS))
            if np.any((conf < 0) | (conf > 1)):
                raise ValidationError("confidence: values outside [0, 1], expected [0, 1]")
        _set(self, "keypoints", kp)
        _set(self, "valid", valid)
        _set(self, "timestamps", ts)
        _set(self, "rate_hz", check_positive("rate_hz", self.rate_hz))
        _set(self, "confidence", conf)

    @classmethod
    def from_keypoints(
        cls, keypoints: np.ndarray, rate_hz: float, handedness: Handedness = "right"
    ) -> "HandTrajectory":
        """Build from a (T, 21, 3) array; NaN entries become invalid keypoints."""
        kp = np.asarray(keypoints, dtype=np.float64)
        if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3):
            raise ValidationError(f"keypoints: shape {kp.shape}, expected (T, {NUM_KEYPOINTS}, 3)")
        valid = np.isfinite(kp).all(axis=-1)
        return cls(kp, valid, _uniform_timestamps(len(kp), rate_hz), rate_hz, handedness)

    @property
    def num_frames(self) -> int:
        return len(self.keypoints)

    def replace(self, **changes: object) -> "HandTrajectory":
        """A copy with some fields changed (validated again)."""
        fields = dict(
            keypoints=self.keypoints, valid=self.valid, timestamps=self.timestamps,
            rate_hz=self.rate_hz, handedness=self.handedness, confidence=self.confidence,
        )
        fields.update(changes)
        return HandTrajectory(**fields)  # type: ignore[arg-type]


#: The tool offset for the Franka Panda hand, metres along the tool axes (x, y, z): the
#: one constant a user sets once for this gripper, for every task and every person (the
#: authors set theirs once, 0.062 m, for their Robotiq 2F-85). Why 0.12 m along the
#: approach axis: the Panda holds an object at its TCP, midway between its finger pads;
#: a person holds a small object between the thumb pad and the finger pads, and for the
#: typical adult hand of the hand model (`sim.hand_model.HandShape()`, bone lengths
#: from the release demo) that pinch point (B + C) / 2 lies 0.116-0.129 m in front of
#: the wrist keypoint along the retargeting approach axis for apertures |B - C| of
#: 3-6.4 cm (0.121 m at 4 cm; x and y offsets below 0.1 mm), so the TCP goes there.
#: It is derived from the hand and the gripper, not fitted to any result; hands that
#: are larger or smaller, or grasp with the palm or the fingers' middle, miss it.
PANDA_TOOL_OFFSET: tuple[float, float, float] = (0.0, 0.0, 0.12)


@dataclass(frozen=True)
class RetargetParams:
    """How a hand becomes a gripper pose and opening (DESIGN.md section 2).

    Attributes:
        variant: "all-fingers" (C = mean of index, middle, ring, pinky tips; the
            paper's) or "thumb-index" (C = index tip; the paper's ablation).
        max_width: gripper's maximum opening in metres (Panda hand: 0.08).
        close_threshold: the gripper is commanded closed when the normalized opening
            |B - C| / max_width is below this fraction (paper: 0.8).
        tool_offset: (3,) metres, added to the wrist position along the tool axes to
            give the TCP position. The paper puts the end effector at the wrist (0);
            `PANDA_TOOL_OFFSET` is the constant for the Panda hand.
        smoothing: keypoint filter before retargeting: "none", "ema" (the authors',
            alpha 0.1; it lags) or "zero-phase" (forward-backward Butterworth; the
            default, no lag).
        ema_alpha: weight of the new sample in the EMA.
        cutoff_hz: cutoff of the zero-phase low-pass filter.
        max_gap_s: invalid keypoint runs up to this long are interpolated; longer
            ones stay invalid.
        outlier_threshold: metres; a keypoint farther than this from its running
            median (over `outlier_window` frames) is treated as invalid. 0 disables.
        outlier_window: odd number of frames of that running median.
    """

    variant: Variant = "all-fingers"
    max_width: float = 0.08
    close_threshold: float = 0.8
    tool_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    smoothing: Smoothing = "zero-phase"
    ema_alpha: float = 0.1
    cutoff_hz: float = 3.0
    max_gap_s: float = 0.5
    outlier_threshold: float = 0.03
    outlier_window: int = 15

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValidationError(f"variant: {self.variant!r}, expected one of {', '.join(VARIANTS)}")
        if self.smoothing not in SMOOTHINGS:
            raise ValidationError(f"smoothing: {self.smoothing!r}, expected one of {', '.join(SMOOTHINGS)}")
        check_positive("max_width", self.max_width)
        check_unit_interval("close_threshold", self.close_threshold)
        check_unit_interval("ema_alpha", self.ema_alpha, open_low=True)
        check_positive("cutoff_hz", self.cutoff_hz)
        if not (np.isfinite(self.max_gap_s) and self.max_gap_s >= 0):
            raise ValidationError(f"max_gap_s: {self.max_gap_s!r}, expected a number >= 0")
        if not (np.isfinite(self.outlier_threshold) and self.outlier_threshold >= 0):
            raise ValidationError(f"outlier_threshold: {self.outlier_threshold!r}, expected metres >= 0 (0 disables)")
        w = self.outlier_window
        if isinstance(w, bool) or not isinstance(w, (int, np.integer)) or w < 1 or w % 2 == 0:
            raise ValidationError(f"outlier_window: {self.outlier_window!r}, expected an odd number of frames")
        offset = as_array("tool_offset", self.tool_offset, (3,))
        _set(self, "tool_offset", tuple(float(v) for v in offset))


@dataclass(frozen=True, eq=False)
class RetargetedTrajectory:
    """Gripper poses and openings retargeted from a hand trajectory.

    Attributes:
        tcp_poses: (T, 4, 4) float64, pose of the tool centre point (Panda
            `panda_hand_tcp`) in the robot base frame.
        opening: (T,) normalized opening |B - C| / max_width, clipped to [0, 1].
        closed: (T,) bool, True where the gripper is commanded closed.
        degenerate: (T,) bool, frames whose keypoints could not define a pose
            (missing or collinear); their poses are interpolated from neighbours.
        timestamps: (T,) seconds.
        rate_hz: nominal rate in Hz.
        params: the parameters that produced this trajectory.
    """

    tcp_poses: np.ndarray
    opening: np.ndarray
    closed: np.ndarray
    degenerate: np.ndarray
    timestamps: np.ndarray
    rate_hz: float
    params: RetargetParams = field(default_factory=RetargetParams)

    def __post_init__(self) -> None:
        poses = as_array("tcp_poses", self.tcp_poses, (None, 4, 4))
        opening = as_array("opening", self.opening, (None,))
        closed = as_array("closed", self.closed, (None,), bool)
        degenerate = as_array("degenerate", self.degenerate, (None,), bool)
        ts = as_array("timestamps", self.timestamps, (None,))
        same_length(["tcp_poses", "opening", "closed", "degenerate", "timestamps"],
                    [poses, opening, closed, degenerate, ts])
        check_timestamps("timestamps", ts)
        if np.any((opening < 0) | (opening > 1)):
            raise ValidationError("opening: values outside [0, 1], expected a normalized opening")
        _set(self, "tcp_poses", poses)
        _set(self, "opening", opening)
        _set(self, "closed", closed)
        _set(self, "degenerate", degenerate)
        _set(self, "timestamps", ts)
        _set(self, "rate_hz", check_positive("rate_hz", self.rate_hz))

    @property
    def num_frames(self) -> int:
        return len(self.tcp_poses)

    @property
    def gripper_closing(self) -> np.ndarray:
        """(T,) gripper command in [0, 1] (1 = closed): fully closed below the
        threshold, otherwise 1 - opening, as the authors do."""
        return np.where(self.closed, 1.0, 1.0 - self.opening)


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """Arm joint positions over time.

    Attributes:
        q: (T, 7) float64 radians, Panda joints 1-7.
        timestamps: (T,) seconds.
        rate_hz: nominal rate in Hz.
    """

    q: np.ndarray
    timestamps: np.ndarray
    rate_hz: float

    def __post_init__(self) -> None:
        q = as_array("q", self.q, (None, NUM_ARM_JOINTS))
        ts = as_array("timestamps", self.timestamps, (None,))
        same_length(["q", "timestamps"], [q, ts])
        check_timestamps("timestamps", ts)
        _set(self, "q", q)
        _set(self, "timestamps", ts)
        _set(self, "rate_hz", check_positive("rate_hz", self.rate_hz))

    @property
    def num_frames(self) -> int:
        return len(self.q)


@dataclass(frozen=True, eq=False)
class IKResult:
    """Inverse kinematics of a TCP pose trajectory.

    Attributes:
        joints: the joint trajectory found.
        position_error: (T,) metres, |p_fk - p_target|.
        rotation_error: (T,) radians, angle of R_fk^T R_target.
        reachable: (T,) bool, errors within the solver's tolerances.
    """

    joints: JointTrajectory
    position_error: np.ndarray
    rotation_error: np.ndarray
    reachable: np.ndarray

    def __post_init__(self) -> None:
        n = self.joints.num_frames
        _set(self, "position_error", as_array("position_error", self.position_error, (n,)))
        _set(self, "rotation_error", as_array("rotation_error", self.rotation_error, (n,)))
        _set(self, "reachable", as_array("reachable", self.reachable, (n,), bool))


@dataclass(frozen=True, eq=False)
class ActionChunk:
    """H robot actions in the DROID layout.

    Attributes:
        actions: (H, 8) float64: columns 0-6 joint velocities in rad/s, column 7 the
            gripper closing in [0, 1] (1 = closed).
        rate_hz: control rate at which each action is held for 1 / rate_hz seconds.
    """

    actions: np.ndarray
    rate_hz: float = 15.0

    def __post_init__(self) -> None:
        a = as_array("actions", self.actions, (None, ACTION_DIM))
        if np.any((a[:, -1] < 0) | (a[:, -1] > 1)):
            raise ValidationError("actions: gripper column outside [0, 1], expected a closing in [0, 1]")
        _set(self, "actions", a)
        _set(self, "rate_hz", check_positive("rate_hz", self.rate_hz))

    @property
    def horizon(self) -> int:
        return len(self.actions)

    @property
    def joint_velocities(self) -> np.ndarray:
        """(H, 7) rad/s."""
        return self.actions[:, :NUM_ARM_JOINTS]

    @property
    def gripper(self) -> np.ndarray:
        """(H,) closing in [0, 1]."""
        return self.actions[:, NUM_ARM_JOINTS]
