"""Synthetic human hand demonstrations (issue 3 item 4; a person, not the robot: issue 12 item 3).

A kinematic right hand does a task the way a person does it and is "captured" as 21
keypoints with tracking noise, glitches and dropouts. The result is a `HandTrajectory`
like the authors' release demos, plus the ground truth it was made from, so that every
difference between human and robot is a documented, reportable parameter
(`HumanDemoParams`) and none is hidden in the code. Why each number is what it is:
the docstrings below, `sim.human_strategies`, `sim.human_noise` and docs/human-model.md.

Pipeline of `synthesize_demo` (strategy "person", the default):

1. `TaskEnv(task, layout)` is reset and the task's human strategy
   (`sim.human_strategies.strategy_for`) reads the privileged object state, as the
   experts do, and gives *hand* keyframes: palm-frame poses that put a point of the
   hand (finger pads, palm, pinch, ...) on a contact point of the object, with the
   hand turned relative to the object and a finger closure of the strategy's posture.
   The hand starts at rest (`REST_WRIST_M`), not at the robot's ready pose. The
   expert plan is not read.
2. Human timing (`human_timing`): every segment lasts at least what the strategy asks
   (a slow final approach, 0.4 s finger motions) and long enough that a minimum-jerk
   move peaks at the human's wrist speed (`peak_speed_m_s`,
   `peak_angular_speed_rad_s`); durations are divided by `speed` and rounded to whole
   frames; rests of `start_hold_s` / `end_hold_s`; an optional smooth monotone time
   warp (`warp_amplitude`). Poses and closures follow the same minimum-jerk law.
3. A per-demo jitter moves and turns the hand about its contact point
   (`grasp_jitter_m`, `rotation_jitter_rad`).
4. The hand model (`hand_model.palm_frame_keypoints`) gives the 21 keypoints of each
   frame's closure, placed at the palm pose. The retargeting frame, the aperture
   |B - C| and the TCP (with the one `PANDA_TOOL_OFFSET`) follow from the keypoints,
   never the other way round.
5. Capture: an optional rig calibration error (one rigid transform), AR(1) Gaussian
   noise, glitch bursts in which keypoints go off and stay off for a while, keypoint
   and whole-frame dropouts (NaN, invalid); sized from the release demo
   (`sim.human_noise`).

Strategy "robot_plan" (and any task without a human strategy, such as a test's toy
task) is the human before issue 12: the robot expert's TCP keyframes from the robot's
ready pose, the hand's grasp point `wrist_back` in front of the wrist held on the TCP,
fingers closing when the robot's gripper would; retargeting it with its own grasp
point (`HumanDemoParams.grasp_point`) recovers the expert plan.

The hand model itself (`HandShape`, `FingerFlexion`, `sample_hand_shape`,
`aperture_range`, `canonical_hand`, `hand_keypoints`, `CHAINS`, ...) lives in
`demodiffusion_core.sim.hand_model`; its public names are re-exported here.

Units: metres, radians, seconds; world = robot base frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.expert import min_jerk
from demodiffusion_core.sim.hand_model import (
    BONE_PROPORTION_SD,
    CHAINS,
    DEFAULT_BONES,
    FINGERS,
    HAND_SCALE_SD,
    FingerFlexion,
    HandShape,
    aperture_range,
    canonical_hand,
    hand_keypoints,
    sample_hand_shape,
)
from demodiffusion_core.retarget.gripper import finger_points, gripper_frames
from demodiffusion_core.sim.hand_model import palm_frame_keypoints
from demodiffusion_core.sim.human_strategies import HAND_POINTS, HumanStrategy, strategy_for
from demodiffusion_core.sim.task import Keyframe, Layout, Task, TaskEnv
from demodiffusion_core.types import NUM_KEYPOINTS, PANDA_TOOL_OFFSET, HandTrajectory

#: `HumanDemoParams.strategy` values: "person" (the task's human strategy) and
#: "robot_plan" (the robot expert's keyframes with a hand attached).
STRATEGY_KINDS = ("person", "robot_plan")

# Public API: this module's demo synthesis (HumanDemo, HumanDemoParams, human_timing,
# retarget_tool_offset, synthesize_demo) plus the hand model's public names, re-exported
# from sim.hand_model so that `from demodiffusion_core.sim.human import ...` keeps working.
__all__ = [
    "BONE_PROPORTION_SD",
    "CHAINS",
    "DEFAULT_BONES",
    "FINGERS",
    "HAND_SCALE_SD",
    "FingerFlexion",
    "HandShape",
    "HumanDemo",
    "HumanDemoParams",
    "aperture_range",
    "canonical_hand",
    "hand_keypoints",
    "human_timing",
    "retarget_tool_offset",
    "sample_hand_shape",
    "synthesize_demo",
]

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
        The capture defaults are sized from the release demo's measured tracking
        statistics (`sim.human_noise.tracking_statistics`, `RELEASE_STATISTICS`;
        command and numbers in that module and in docs/human-model.md): outside its
        glitch, bone-length std median 1.8 mm (0.5-4.5 mm per bone) and keypoint
        second-difference std 1.73 mm per axis; one glitch burst of 6.5 s in 18.8 s in
        which 25 % of the keypoints are off per frame (staying off the next frame with
        probability 0.51), 44 mm median / 66 mm p90 from the trend.
        noise_sigma_m: Gaussian keypoint noise per axis, metres, independent between
            keypoints and axes. Default 0.0013: a bone's length then varies with std
            about sqrt(2) sigma; on our synthetic demos 1.3 mm gives a bone-length std
            median of 1.78 mm (release: 1.80).
        noise_correlation_s: time constant of the noise, seconds: a first-order
            autoregressive process with stationary standard deviation noise_sigma_m
            (0 = white). Default 0.2: with sigma 1.3 mm it gives a second-difference
            std of 1.5-1.7 mm on our demos, motion included (release: 1.73); white
            noise of that sigma gives 3.2 mm, 0.5 s gives 1.1 mm. Error common to the
            whole hand (a rigid offset) changes neither statistic: it is the
            calibration error below.
        glitch_rate_hz: expected tracking-glitch bursts per second (default 0.053:
            the release demo's one burst in 18.8 s).
        glitch_duration_s: (min, max) seconds of a burst, uniform (default (3.25,
            9.75): +-50 % around the release demo's one burst of 6.5 s).
        glitch_off_fraction: fraction of keypoints off in a frame of a burst (default
            0.375: with the errors below, 2/3 of the off keypoints land beyond the 3 cm
            the measurement detects, so it measures 0.25, as on the release demo).
        glitch_persistence: probability that a keypoint off stays off the next frame
            (default 0.51, measured); its error is kept while it stays off (the
            release alternates between two triangulations of a keypoint).
        glitch_sigma_m: standard deviation per axis of an off keypoint's error, metres
            (default 0.024: of a 3D Gaussian of 24 mm, the errors beyond 3 cm have median
            44 mm and 90th percentile 64 mm; release: 44 / 66 mm).
        dropout_prob: probability that a keypoint is missing in a frame (NaN,
            invalid), independently (default 0.005).
        frame_dropout_prob: probability that a whole frame is missing (hand not
            detected; default 0.01). The release demo itself has no missing frames.
        calibration_error_m, calibration_error_rad: an optional error of the capture
            rig's calibration: one rigid transform of the whole tracked hand per demo,
            a translation ~ N(0, calibration_error_m) and a rotation ~ N(0,
            calibration_error_rad) per axis about `RIG_CENTRE_M` (`calibration_error`).
            Default 0 (off). `RELEASE_CALIBRATION_ERROR_M` (0.012) is the size of the
            authors' own rig corrections (see there).
    Strategy:
        strategy: "person" (default): the task's human strategy
            (`sim.human_strategies`); tasks without one fall back to "robot_plan":
            the robot expert's keyframes with the hand's grasp point (wrist_back,
            lateral_offset, rotation_offset) on the TCP, the human before issue 12.
        In "person" mode grasp_jitter_m and rotation_jitter_rad move and turn the
        hand about its contact point, once per demo; wrist_back, lateral_offset,
        rotation_offset, open_aperture_m, grasp_aperture_m, finger_motion_s and
        flexion are the robot-plan human's only (a person's posture and finger timing
        come from the strategy).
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
    noise_sigma_m: float = 0.0013
    noise_correlation_s: float = 0.2
    glitch_rate_hz: float = 0.053
    glitch_duration_s: tuple[float, float] = (3.25, 9.75)
    glitch_off_fraction: float = 0.375
    glitch_persistence: float = 0.51
    glitch_sigma_m: float = 0.024
    dropout_prob: float = 0.005
    frame_dropout_prob: float = 0.01
    strategy: str = "person"
    calibration_error_m: float = 0.0
    calibration_error_rad: float = 0.0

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
                     "glitch_sigma_m", "calibration_error_m", "calibration_error_rad"):
            nonneg(name)
        if self.strategy not in STRATEGY_KINDS:
            raise ValidationError(f"strategy: {self.strategy!r}, expected one of {list(STRATEGY_KINDS)}")
        for name in ("rate_hz", "peak_speed_m_s", "peak_angular_speed_rad_s", "speed",
                     "open_aperture_m", "grasp_aperture_m"):
            positive(name)
        for name in ("dropout_prob", "frame_dropout_prob", "glitch_persistence"):
            v = getattr(self, name)
            if not (0.0 <= v < 1.0):
                raise ValidationError(f"{name}: {v!r}, expected a probability in [0, 1)")
        if not 0.0 < self.glitch_off_fraction <= 1.0:
            raise ValidationError(f"glitch_off_fraction: {self.glitch_off_fraction!r}, expected a fraction in (0, 1]")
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
        """The same human with perfect capture: no noise, glitches, dropouts, calibration
        error, time warp or per-demo grasp jitter (the strategy, grasp geometry and pace
        remain)."""
        return replace(self, noise_sigma_m=0.0, glitch_rate_hz=0.0, dropout_prob=0.0, frame_dropout_prob=0.0,
                       warp_amplitude=0.0, grasp_jitter_m=0.0, rotation_jitter_rad=0.0, calibration_error_m=0.0,
                       calibration_error_rad=0.0)

    def grasp_point(self) -> np.ndarray:
        """(3,) metres: the nominal grasp point in the hand frame."""
        return np.array([self.lateral_offset[0], self.lateral_offset[1], self.wrist_back])


def retarget_tool_offset(params: HumanDemoParams | None = None) -> np.ndarray:
    """(3,) the `RetargetParams.tool_offset` to retarget any synthetic human with: the
    one Panda constant `types.PANDA_TOOL_OFFSET`, whatever the human or the task.

    `params` is accepted and ignored: the offset is a property of the gripper and of
    a typical hand, set once, not of one demo (until issue 12 it was this human's
    exact grasp point, which handed retargeting what no user can know).
    """
    return np.array(PANDA_TOOL_OFFSET, dtype=np.float64)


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
        strategy: the task's strategy name ("robot_plan" for the expert-plan human).
        description: what the hand does (the strategy's sentence).
        hand_point: the hand point that makes the contacts (`HAND_POINTS`; "" for
            the robot-plan human).
        palm_poses: (T, 4, 4) true palm-frame poses (person only; None otherwise).
        contact_frames: (K,) frames at which the strategy's contacts are reached
            (person only): at frame contact_frames[i] the hand point of the clean
            keypoints is at contact_points[i] (exactly without time warp).
        contact_points: (K, 3) those contact points on the objects, world, metres
            (with this demo's jitter shift).

    For the person, `keyframes` and `start_pose` are palm-frame poses (Keyframe's
    "gripper" is the finger closure), `gripper` is the finger closure per frame
    (0 open .. 1 closed of the strategy's posture), `tcp_poses` is where retargeting
    with `PANDA_TOOL_OFFSET` puts the TCP for the clean keypoints, `grasp_point` the
    hand point in the palm frame at the strongest closure, `rotation_offset` the
    per-demo jitter rotation.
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
    strategy: str = "robot_plan"
    description: str = "the robot expert's plan with the hand's grasp point on the TCP"
    hand_point: str = ""
    palm_poses: np.ndarray | None = None
    contact_frames: np.ndarray | None = None
    contact_points: np.ndarray | None = None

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
            "strategy": self.strategy,
            "description": self.description,
            "hand_point": self.hand_point,
            "contacts": [{"frame": int(f), "point_m": [float(v) for v in p]}
                         for f, p in zip(self.contact_frames if self.contact_frames is not None else [],
                                         self.contact_points if self.contact_points is not None else [])],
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
            s = float(np.clip(min_jerk(np.array([(tk - self.ends[i - 1]) / (self.ends[i] - self.ends[i - 1])]))[0], 0, 1))
            rot = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]])))([s])
            out[k, :3, :3] = rot.as_matrix()[0]
            out[k, :3, 3] = a[:3, 3] + s * (b[:3, 3] - a[:3, 3])
        return out

    def gripper(self, t: np.ndarray) -> np.ndarray:
        return np.asarray(self.grips)[self.segment(np.asarray(t, dtype=np.float64))]

    def value(self, t: np.ndarray) -> np.ndarray:
        """The keyframes' scalar (a finger closure) interpolated with the same
        minimum-jerk law as the pose, segment by segment."""
        t = np.asarray(t, dtype=np.float64)
        seg = self.segment(t)
        grips = np.asarray(self.grips)
        out = np.full(len(t), grips[0])
        moving = seg > 0
        i = seg[moving]
        u = (t[moving] - self.ends[i - 1]) / (self.ends[i] - self.ends[i - 1])
        out[moving] = grips[i - 1] + min_jerk(u) * (grips[i] - grips[i - 1])
        return out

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


def _glitch_errors(burst: np.ndarray, params: HumanDemoParams, rng: np.random.Generator) -> np.ndarray:
    """(n, 21, 3) errors of the keypoints that are off inside glitch bursts (0 elsewhere).

    Inside a burst each keypoint is off or on by a two-state Markov chain whose
    stationary off fraction is `glitch_off_fraction` and whose off -> off probability
    is `glitch_persistence` (so on -> off = f (1 - p) / (1 - f)); an off keypoint's error
    ~ N(0, glitch_sigma_m) per axis is drawn when it goes off and kept while it stays off.
    """
    n = len(burst)
    f, p = params.glitch_off_fraction, params.glitch_persistence
    on_to_off = 1.0 if f >= 1.0 else min(1.0, f * (1.0 - p) / (1.0 - f))
    draws = rng.random((n, NUM_KEYPOINTS))
    fresh = rng.normal(0.0, 1.0, (n, NUM_KEYPOINTS, 3)) * params.glitch_sigma_m
    out = np.zeros((n, NUM_KEYPOINTS, 3))
    off = np.zeros(NUM_KEYPOINTS, dtype=bool)
    current = np.zeros((NUM_KEYPOINTS, 3))
    for t in range(n):
        if not burst[t]:
            off[:] = False
            continue
        stay = off & (draws[t] < p)
        start = ~off & (draws[t] < (f if t == 0 or not burst[t - 1] else on_to_off))
        current[start] = fresh[t, start]
        off = stay | start
        out[t, off] = current[off]
    return out


def _capture(clean: np.ndarray, params: HumanDemoParams, rng: np.random.Generator) -> HandTrajectory:
    """The tracked hand: calibration error (a rigid transform, off by default), AR(1)
    tracking noise, glitch bursts, keypoint and frame dropouts."""
    n = len(clean)
    measured = clean
    if params.calibration_error_m > 0 or params.calibration_error_rad > 0:
        measured = calibration_error(clean, params.calibration_error_m, params.calibration_error_rad,
                                     np.random.default_rng(rng.integers(1 << 63)))
    noisy = measured + _tracking_noise(clean.shape, params, rng)
    noisy += _glitch_errors(_glitch_mask(n, params.rate_hz, params, rng), params, rng)
    valid = rng.random((n, NUM_KEYPOINTS)) >= params.dropout_prob
    valid &= (rng.random(n) >= params.frame_dropout_prob)[:, None]
    noisy[~valid] = np.nan
    return HandTrajectory(noisy, valid, np.arange(n) / params.rate_hz, params.rate_hz, "right")


#: Centre of the rig's working volume (m, robot base frame) about which a calibration
#: rotation error turns the tracked hand: the middle of the tasks' objects, 10 cm up.
RIG_CENTRE_M = (0.50, -0.05, 0.10)
#: Size of a calibration error like the authors' own (per axis, metres): their release
#: rig (camera.yaml, `mv_shift`) carries hand-made corrections of the four camera
#: positions of 0.3, 3.7, 5.0 and 5.2 cm (RMS 2.3 cm per axis and camera); a point
#: triangulated from four views with independent errors of that size is off by about
#: 2.3 / sqrt(4) = 1.2 cm. Use it as `calibration_error_m`; the default is 0 (off).
RELEASE_CALIBRATION_ERROR_M = 0.012


def calibration_error(keypoints: np.ndarray, sigma_m: float, sigma_rad: float,
                      rng: np.random.Generator) -> np.ndarray:
    """(T, 21, 3) the keypoints seen through a mis-calibrated rig: one rigid transform
    for the whole demo, a rotation ~ N(0, sigma_rad) per axis about `RIG_CENTRE_M` and
    a translation ~ N(0, sigma_m) per axis (what an extrinsic error of the whole rig
    relative to the robot does to triangulated points)."""
    R = Rotation.from_rotvec(rng.normal(0.0, 1.0, 3) * sigma_rad).as_matrix()
    shift = rng.normal(0.0, 1.0, 3) * sigma_m
    centre = np.asarray(RIG_CENTRE_M)
    return (keypoints - centre) @ R.T + centre + shift


def synthesize_demo(
    task: Task, params: HumanDemoParams | None = None, rng: np.random.Generator | None = None,
    layout: Layout | None = None,
) -> HumanDemo:
    """A synthetic human performing `task` in `layout` (default: its nominal scene).

    With `params.strategy == "person"` (the default) the hand does what the task's
    human strategy says (`sim.human_strategies`): its own contacts, orientation, finger
    posture and approach, at a person's pace; a task without a strategy (a test's toy
    task) and `strategy == "robot_plan"` replay the robot expert's keyframes with the
    hand's grasp point on the TCP instead.

    Args:
        task: any Task.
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
    strategy = strategy_for(task) if params.strategy == "person" else None
    if strategy is None:
        return _robot_plan_demo(task, params, rng, layout)
    return _person_demo(task, strategy, params, rng, layout)


def _person_demo(task: Task, strategy: HumanStrategy, params: HumanDemoParams, rng: np.random.Generator,
                 layout: Layout) -> HumanDemo:
    shape = params.shape if params.shape is not None else sample_hand_shape(rng)
    env = TaskEnv(task, layout)
    try:
        env.reset()
        plan = strategy.plan(task, env, shape)
    finally:
        env.close()
    start = plan.start
    raw = [Keyframe(k.palm_pose, k.closure, k.duration) for k in plan.keyframes]
    keyframes = human_timing(start.palm_pose, raw, params, start.closure)
    # Contacts: each plan keyframe's end time (the holds human_timing adds at both ends
    # shift them by the start hold).
    offset = 1 if params.start_hold_s > 0 else 0
    ends = np.cumsum([k.duration for k in keyframes])
    contact_frames, contact_points = [], []
    for j, k in enumerate(plan.keyframes):
        if k.contact is not None:
            contact_frames.append(int(round(ends[j + offset] * params.rate_hz)))
            contact_points.append(k.contact)

    # Per-demo jitter: the hand lands a little off the strategy's point and turned a
    # little (a person does not repeat a contact exactly), about the hand point.
    jitter_shift = rng.normal(0.0, 1.0, 3) * params.grasp_jitter_m
    jitter_rot = Rotation.from_rotvec(rng.normal(0.0, 1.0, 3) * params.rotation_jitter_rad).as_matrix()

    curve = _PlanCurve(start.palm_pose, start.closure, keyframes)
    n = int(round(curve.total * params.rate_hz)) + 1
    tau = _time_warp(n, params.rate_hz, params.warp_amplitude, rng)
    palm = curve.pose(tau)
    closure = np.clip(curve.value(tau), 0.0, 1.0)

    uniq, inverse = np.unique(np.round(closure, 9), return_inverse=True)
    local = np.stack([palm_frame_keypoints(float(c), shape, plan.flexion) for c in uniq])[inverse.reshape(-1)]
    point_local = np.stack([HAND_POINTS[plan.hand_point](kp) for kp in local])
    # Palm rotation R' = R J, position chosen so that the hand point moves by the shift only.
    R = palm[:, :3, :3] @ jitter_rot
    p = (palm[:, :3, 3] + np.einsum("tij,tj->ti", palm[:, :3, :3], point_local)
         - np.einsum("tij,tj->ti", R, point_local) + jitter_shift)
    palm_j = palm.copy()
    palm_j[:, :3, :3], palm_j[:, :3, 3] = R, p
    clean = np.einsum("tij,tkj->tki", R, local) + p[:, None]

    A, B, C = finger_points(clean, "all-fingers")
    wrist_R, ok = gripper_frames(A, B, C)
    if not np.any(ok):
        raise ValidationError(f"task {task.name!r}: the strategy's hand has collinear wrist/thumb/finger tips "
                              "in every frame")
    if not np.all(ok):
        # A tight pinch can bring the thumb tip in line with the mean finger tip, as seen
        # from the wrist: retargeting reports such frames as degenerate; the ground-truth
        # frame carries the nearest well-defined one.
        good = np.flatnonzero(ok)
        nearest = good[np.abs(np.arange(n)[:, None] - good[None]).argmin(axis=1)]
        wrist_R = wrist_R.copy()
        wrist_R[~ok] = wrist_R[nearest[~ok]]
    wrist = np.tile(np.eye(4), (n, 1, 1))
    wrist[:, :3, :3], wrist[:, :3, 3] = wrist_R, A
    aperture = np.linalg.norm(B - C, axis=-1)
    tcp = wrist.copy()
    tcp[:, :3, 3] = A + np.einsum("tij,j->ti", wrist_R, retarget_tool_offset())

    hand = _capture(clean, params, rng)
    grasp_point = HAND_POINTS[plan.hand_point](palm_frame_keypoints(float(np.max(closure)), shape, plan.flexion))
    cf = np.asarray(contact_frames, dtype=int)
    cp = np.asarray(contact_points, dtype=np.float64).reshape(-1, 3) + jitter_shift
    for arr in (tcp, closure, aperture, wrist, clean, grasp_point, jitter_rot, tau, palm_j, cf, cp):
        arr.setflags(write=False)
    return HumanDemo(
        hand=hand, layout=layout, params=params, task_name=task.name, shape=shape,
        keyframes=tuple(keyframes), start_pose=np.array(start.palm_pose), tcp_poses=tcp, gripper=closure,
        aperture=aperture, wrist_poses=wrist, clean_keypoints=clean, grasp_point=grasp_point,
        rotation_offset=jitter_rot, warped_time=tau, strategy=plan.strategy, description=plan.description,
        hand_point=plan.hand_point, palm_poses=palm_j, contact_frames=cf, contact_points=cp,
    )


def _robot_plan_demo(task: Task, params: HumanDemoParams, rng: np.random.Generator, layout: Layout) -> HumanDemo:
    """The robot expert's keyframes with the hand's grasp point on the TCP (the
    synthetic human before issue 12; kept for tasks without a human strategy)."""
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
    hand = _capture(clean, params, rng)

    for arr in (tcp, grip, aperture, wrist, clean, grasp_point, rot_off, tau):
        arr.setflags(write=False)
    return HumanDemo(
        hand=hand, layout=layout, params=params, task_name=task.name, shape=shape,
        keyframes=tuple(keyframes), start_pose=start_pose, tcp_poses=tcp, gripper=grip, aperture=aperture,
        wrist_poses=wrist, clean_keypoints=clean, grasp_point=grasp_point, rotation_offset=rot_off,
        warped_time=tau,
    )
