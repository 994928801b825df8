"""How a person does each paper task with their hand: the synthetic human's strategies.

A robot expert (`Task.expert_plan`) plans a parallel gripper: a TCP between two pads, a
binary closing. A person does the same tasks with a hand: fingertips on a laptop lid,
a palm flat on a tissue, a whole-hand grasp around a doll, a pinch on a banana,
fingers hooked over a basket wall. A `HumanStrategy` says, per task, where the hand
touches the object (a point of the hand on a point of the object, in the object's
frame), how the hand is turned relative to the object, and the finger posture; from
the privileged object state (the same the experts read) it produces *hand keyframes*:
palm-frame poses and finger closures. `sim.human.synthesize_demo` times them at a
person's pace (minimum jerk, peak wrist speed) and adds the capture model.

Nothing here reads the expert plan or the gripper geometry, and nothing was chosen to
make any method succeed or fail; the numbers are a person's (sources next to them).
Two postures (the microwave's, the bear's) were changed after a first result was seen;
docs/human-model.md gives the reason and both results.
The hand follows the object through the task's motion (the lid's arc, the door's arc,
the drag, the carry), so the hand path does pass where the object must be pushed or
carried; whether the *robot* then succeeds from the retargeted hand is what the
evaluation measures.

Frames and units. The palm frame (`hand_model.palm_frame_keypoints`): origin the
wrist keypoint, x forward (wrist -> middle MCP), y ulnar (towards the little finger),
z palmar; it is a right hand. World = robot base frame, z up, metres, radians,
seconds. A person stands where the robot stands and reaches forward (+x), as in the
authors' release demo (its hand starts at x = 0.35 m, fingers pointing forward-down).

Hand points (where on the hand the contact is, `HAND_POINTS`):
    finger_pads: pads of the index, middle and ring fingertips: the mean of tips 8,
        12, 16 moved `PAD_DEPTH_M` to the palmar side of each distal phalanx.
    palm: the palm's centre (mean of the wrist and the four MCPs) on the palmar skin,
        `PALM_DEPTH_M` palmar of the bones.
    pinch: midway between the thumb tip (4) and the index tip (8): the object held
        between the two pads.
    thumb_fingers: midway between the thumb tip (4) and the mean of the four finger
        tips (8, 12, 16, 20), the paper's B and C: an object held between the thumb and
        the four fingers' pads (a prismatic four-finger grasp).
    power: where an object held in a whole-hand grasp touches the palm: on the palm's
        skin under the index-ring MCPs; the object lies across the palm there and the
        fingers close until they touch it (`power_closure`).
    hook: where hooked fingers hold an edge: the centroid of the index, middle and
        ring PIP and DIP joints moved `PAD_DEPTH_M` palmar.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, ClassVar

import numpy as np
from scipy.optimize import brentq

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.hand_model import FingerFlexion, HandShape, palm_frame_keypoints
from demodiffusion_core.sim.task import Task, TaskEnv

#: Soft tissue between a finger's bone axis (where the keypoints are) and its pad
#: surface, metres: adult fingertips are 13-16 mm thick (distal phalanx breadth and
#: depth in hand anthropometry), so about 7-8 mm.
PAD_DEPTH_M = 0.0075
#: Palm: the metacarpals lie about 13-15 mm under the palmar skin (a palm is 25-30 mm
#: thick at the metacarpal heads); the wrist keypoint is a joint centre, deeper.
PALM_DEPTH_M = 0.015
#: Where a person's hand rests before and after the task: the release demo's first
#: frame has the wrist at (0.35, -0.04, 0.40) m with the fingers pointing forward and
#: down; rounded.
REST_WRIST_M = (0.35, -0.02, 0.38)
#: Final approach: a person slows down for the last few centimetres before contact
#: (the deceleration phase of reach-to-grasp is 30-40 % of the movement time); we
#: model it as its own short, slow move from `APPROACH_STANDOFF_M` off the surface,
#: lasting at least `APPROACH_S`.
APPROACH_STANDOFF_M = 0.05
APPROACH_S = 0.8
#: Fingers closing on or opening from an object: 0.3-0.5 s in grasping studies.
FINGER_MOTION_S = 0.4
#: Articulated objects are swept in steps of this angle (the hand follows the arc
#: through a keyframe per step; chords of a 15 degree step stay within 1.5 mm of the
#: arc of a 19 cm lid).
ARC_STEP_RAD = float(np.radians(15.0))

#: Finger postures (open c = 0 .. closed c = 1) a person uses, besides the relaxed
#: `FingerFlexion()` of the hand model.
#: A flat hand pressing on something: fingers straight (MCP/PIP 0-0.1 rad), the thumb
#: in the palm's plane beside the index (no abduction), as a hand lies on a table.
FLAT = FingerFlexion(mcp_open=0.0, mcp_closed=0.25, pip_open=0.05, pip_closed=0.25,
                     thumb_abduction_open=0.0, thumb_abduction_closed=0.3, thumb_flex_open=0.0,
                     thumb_flex_closed=0.3, thumb_spread_open=0.55, thumb_spread_closed=0.45)
#: A hook grip (fingers over an edge): little MCP flexion, strong PIP flexion (a hook
#: grip's fingers are bent about 90 degrees at the PIP, 45-60 at the DIP).
HOOK = FingerFlexion(mcp_open=0.15, mcp_closed=0.35, pip_open=0.3, pip_closed=1.55, dip_ratio=0.6,
                     thumb_abduction_open=0.35, thumb_abduction_closed=0.45, thumb_flex_open=0.0,
                     thumb_flex_closed=0.4)
#: A whole-hand (power) grasp: the hand model's default closing (MCP 1.0, PIP 0.9 rad
#: at c = 1) wraps the fingers around a 3-5 cm object.
POWER = FingerFlexion()
#: A precision pinch: the default closing brings the thumb tip to the index tip.
PINCH = FingerFlexion()
#: A prismatic four-finger grasp (the thumb against the four fingers' pads, as a thin
#: elongated object is held): the same default closing, read on all four finger tips.
PRISMATIC = FingerFlexion()
RELAXED = FingerFlexion()


# ------------------------------------------------------------------ hand geometry


def _distal_pad_normals(kp: np.ndarray, fingers: tuple[int, ...]) -> np.ndarray:
    """(len(fingers), 3) unit normals of the palmar side of each finger's distal phalanx."""
    out = []
    for f in fingers:
        tip, dip, mcp = kp[4 * f + 4], kp[4 * f + 3], kp[4 * f + 1]
        u = tip - dip
        u /= np.linalg.norm(u)
        # The finger flexes in the plane of its metacarpal direction and the palm normal;
        # its lateral axis is that plane's normal.
        d0 = mcp - kp[0]
        lateral = np.cross(d0, np.array([0.0, 0.0, 1.0]))
        n = np.cross(lateral, u)
        out.append(n / np.linalg.norm(n))
    return np.asarray(out)


def _finger_pads(kp: np.ndarray) -> np.ndarray:
    fingers = (1, 2, 3)
    tips = kp[[4 * f + 4 for f in fingers]]
    return (tips + PAD_DEPTH_M * _distal_pad_normals(kp, fingers)).mean(axis=0)


def _palm(kp: np.ndarray) -> np.ndarray:
    return kp[[0, 5, 9, 13, 17]].mean(axis=0) + np.array([0.0, 0.0, PALM_DEPTH_M])


def _pinch(kp: np.ndarray) -> np.ndarray:
    return 0.5 * (kp[4] + kp[8])


def _thumb_fingers(kp: np.ndarray) -> np.ndarray:
    return 0.5 * (kp[4] + kp[[8, 12, 16, 20]].mean(axis=0))


def _power(kp: np.ndarray) -> np.ndarray:
    mcp = kp[[5, 9, 13]].mean(axis=0)
    return np.array([mcp[0], mcp[1], _palm(kp)[2]])


def _segment_distance(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(S,) distances from a point to the segments a[s] -> b[s]."""
    ab = b - a
    t = np.clip(((point - a) * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1), 1e-18), 0.0, 1.0)
    return np.linalg.norm(point - (a + t[:, None] * ab), axis=1)


def power_closure(shape: HandShape, flexion: FingerFlexion, radius_m: float) -> float:
    """The closure at which a whole-hand grasp's fingers touch a cylinder of `radius_m`
    lying across the palm on the "power" hand point (its axis `radius_m` palmar of it):
    the first closure where the index, middle or ring finger's skin (`PAD_DEPTH_M`
    around the bones) reaches the cylinder (grid of 41 closures, then Brent)."""

    def gap(c: float) -> float:
        kp = palm_frame_keypoints(c, shape, flexion)
        axis = HAND_POINTS["power"](kp) + np.array([0.0, 0.0, radius_m])
        a = np.array([kp[4 * f + j] for f in (1, 2, 3) for j in (1, 2, 3)])
        b = np.array([kp[4 * f + j + 1] for f in (1, 2, 3) for j in (1, 2, 3)])
        return float(_segment_distance(axis, a, b).min() - PAD_DEPTH_M - radius_m)

    grid = np.linspace(0.0, 1.0, 41)
    values = np.array([gap(c) for c in grid])
    touching = np.flatnonzero(values <= 0)
    if len(touching) == 0:
        return 1.0
    i = int(touching[0])
    if i == 0:
        return 0.0
    return float(brentq(gap, grid[i - 1], grid[i], xtol=1e-9))


def _hook(kp: np.ndarray) -> np.ndarray:
    joints = kp[[6, 7, 10, 11, 14, 15]].mean(axis=0)
    return joints + PAD_DEPTH_M * _distal_pad_normals(kp, (1, 2, 3)).mean(axis=0)


#: Hand point name -> function of (21, 3) palm-frame keypoints -> (3,) palm-frame point.
HAND_POINTS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "finger_pads": _finger_pads, "palm": _palm, "pinch": _pinch, "power": _power, "hook": _hook,
    "thumb_fingers": _thumb_fingers,
}


def hand_point(name: str, keypoints: np.ndarray) -> np.ndarray:
    """(3,) the named hand point of (21, 3) keypoints, in the keypoints' frame.

    The keypoints may be in any frame: the point is computed in the palm frame they
    define (wrist 0, middle MCP 9, index MCP 5, little MCP 17) and mapped back.
    """
    if name not in HAND_POINTS:
        raise ValidationError(f"hand point: {name!r}, expected one of {sorted(HAND_POINTS)}")
    kp = np.asarray(keypoints, dtype=np.float64)
    R = palm_rotation_of(kp)
    local = (kp - kp[0]) @ R
    return R @ HAND_POINTS[name](local) + kp[0]


def palm_rotation_of(keypoints: np.ndarray) -> np.ndarray:
    """(3, 3) palm-frame rotation (columns forward, ulnar, palmar) of (21, 3) keypoints."""
    kp = np.asarray(keypoints, dtype=np.float64)
    x = kp[9] - kp[0]
    x /= np.linalg.norm(x)
    y = kp[17] - kp[5]
    y -= (y @ x) * x
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def frame_from(forward: np.ndarray, palmar: np.ndarray) -> np.ndarray:
    """(3, 3) palm rotation with x along `forward` and z as close to `palmar` as
    orthogonality allows (y = z x x, ulnar)."""
    x = np.asarray(forward, dtype=np.float64)
    x = x / np.linalg.norm(x)
    z = np.asarray(palmar, dtype=np.float64)
    z = z - (z @ x) * x
    norm = np.linalg.norm(z)
    if norm < 1e-9:
        raise ValidationError("hand orientation: forward and palmar directions are parallel")
    z /= norm
    return np.column_stack([x, np.cross(z, x), z])


def align(local_a: np.ndarray, world_a: np.ndarray, local_b: np.ndarray, world_b: np.ndarray) -> np.ndarray:
    """(3, 3) rotation R with R @ a_local exactly along a_world and R @ b_local as close
    as possible to b_world (both vectors need not be unit)."""

    def triad(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        e1 = a / np.linalg.norm(a)
        e2 = b - (b @ e1) * e1
        e2 /= np.linalg.norm(e2)
        return np.column_stack([e1, e2, np.cross(e1, e2)])

    return triad(np.asarray(world_a, float), np.asarray(world_b, float)) @ triad(
        np.asarray(local_a, float), np.asarray(local_b, float)).T


# ---------------------------------------------------------------------- the plan


@dataclass(frozen=True, eq=False)
class HandKeyframe:
    """A waypoint of the person's hand.

    Attributes:
        palm_pose: (4, 4) world pose of the palm frame (origin = wrist keypoint).
        closure: finger closure in [0, 1] of the strategy's posture.
        duration: shortest time (s) to get here from the previous keyframe; the human
            timing lengthens it to the person's pace.
        contact: (3,) world point the strategy's hand point touches here (on the
            object's surface), or None when the hand is free.
    """

    palm_pose: np.ndarray
    closure: float
    duration: float
    contact: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class HumanPlan:
    """What a person's hand does in one scene.

    Attributes:
        strategy: the strategy's name (the task's).
        description: one sentence: where the hand goes and what it does.
        hand_point: name of the hand point (`HAND_POINTS`) that makes the contact.
        flexion: the finger posture's open and closed joint angles.
        start: the first keyframe (the hand at rest); `keyframes` follow it.
        keyframes: the rest of the plan.
    """

    strategy: str
    description: str
    hand_point: str
    flexion: FingerFlexion
    start: HandKeyframe
    keyframes: tuple[HandKeyframe, ...]


@dataclass
class HandPlanBuilder:
    """Accumulates keyframes for one strategy: places the hand point on contacts."""

    shape: HandShape
    flexion: FingerFlexion
    point: str
    frames: list[HandKeyframe] = field(default_factory=list)

    def local_point(self, closure: float) -> np.ndarray:
        return HAND_POINTS[self.point](palm_frame_keypoints(closure, self.shape, self.flexion))

    def place(self, R: np.ndarray, target: np.ndarray, closure: float, duration: float,
              contact: bool = True) -> HandKeyframe:
        """Append the palm pose with rotation R that puts the hand point on `target`."""
        pose = np.eye(4)
        pose[:3, :3] = R
        pose[:3, 3] = np.asarray(target, dtype=np.float64) - R @ self.local_point(closure)
        kf = HandKeyframe(pose, float(closure), float(duration), np.array(target, float) if contact else None)
        self.frames.append(kf)
        return kf

    def hold(self, closure: float, duration: float) -> HandKeyframe:
        """Append the same placement of the hand point with a new closure (fingers move)."""
        last = self.frames[-1]
        R = last.palm_pose[:3, :3]
        target = last.palm_pose[:3, 3] + R @ self.local_point(last.closure)
        return self.place(R, target, closure, duration, contact=last.contact is not None)

    def plan(self, name: str, description: str) -> HumanPlan:
        return HumanPlan(name, description, self.point, self.flexion, rest_keyframe(), tuple(self.frames))


def rest_keyframe() -> HandKeyframe:
    """The hand at rest: `REST_WRIST_M`, fingers forward and 40 degrees down, palm down,
    relaxed (closure 0.3)."""
    pose = np.eye(4)
    pose[:3, :3] = frame_from(np.array([np.cos(0.7), 0.0, -np.sin(0.7)]), np.array([0.0, 0.0, -1.0]))
    pose[:3, 3] = REST_WRIST_M
    return HandKeyframe(pose, 0.3, 0.5)


def pinch_closure(shape: HandShape, flexion: FingerFlexion, width_m: float, tips: tuple[int, ...] = (8,)) -> float:
    """The closure at which the thumb pad and the pads of the finger tips `tips` (their
    mean; default the index alone) are `width_m` apart (the tip keypoints `width_m + 2
    PAD_DEPTH_M`): the posture follows from the object."""
    def gap(c: float) -> float:
        kp = palm_frame_keypoints(c, shape, flexion)
        return float(np.linalg.norm(kp[list(tips)].mean(axis=0) - kp[4]))

    want = width_m + 2 * PAD_DEPTH_M
    grid = np.linspace(0.0, 1.0, 41)
    values = np.array([gap(c) for c in grid]) - want
    if values[0] <= 0:
        return 0.0
    below = np.flatnonzero(values <= 0)
    if len(below) == 0:
        return 1.0
    i = int(below[0])
    return float(brentq(lambda c: gap(c) - want, grid[i - 1], grid[i], xtol=1e-9))


# ---------------------------------------------------------------- the strategies


class HumanStrategy:
    """Base: one task's human strategy. Subclasses set `task_name`, `hand_point`,
    `flexion`, `description` and implement `build`."""

    task_name: ClassVar[str]
    hand_point: ClassVar[str]
    flexion: ClassVar[FingerFlexion]
    description: ClassVar[str]

    def plan(self, task: Task, env: TaskEnv, shape: HandShape) -> HumanPlan:
        """The person's hand keyframes for the scene `env` is in (reset)."""
        b = HandPlanBuilder(shape, self.flexion, self.hand_point)
        self.build(task, env, b)
        return b.plan(task.name, self.description)

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


def _world(frame: np.ndarray, local: np.ndarray) -> np.ndarray:
    return frame[:3, :3] @ np.asarray(local, float) + frame[:3, 3]


class CloseLaptopHuman(HumanStrategy):
    """Fingertips over the lid's top edge, pulling it down, as in the release demo."""

    task_name = "close_laptop"
    hand_point = "finger_pads"
    flexion = RELAXED
    description = ("relaxed open hand, palm down, fingers pointing away and 20 deg down (the release demo's "
                   "hand); the index/middle/ring pads on the lid's back 1.5 cm below its top edge, following "
                   "the lid's arc down until it lies shut, then the hand lifts away")
    #: The release demo's hand: fingers about 20 degrees below horizontal (its
    #: wrist -> middle MCP direction is (0.9, 0.1, -0.35) while closing).
    pitch_rad: ClassVar[float] = float(np.radians(20.0))
    below_edge_m: ClassVar[float] = 0.015
    closure: ClassVar[float] = 0.3

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        from demodiffusion_core.sim.tasks.close_laptop import lid_back_normal, lid_direction

        g = task.geometry
        frame = task.laptop_frame(env)
        theta0 = task.lid_angle(env)
        rot = frame[:3, :3]
        R = rot @ frame_from(np.array([np.cos(self.pitch_rad), 0.0, -np.sin(self.pitch_rad)]),
                             np.array([-np.sin(self.pitch_rad), 0.0, -np.cos(self.pitch_rad)]))
        radius = g.lid_length - self.below_edge_m

        def contact(theta: float) -> np.ndarray:
            local = g.hinge_local + radius * lid_direction(theta) + g.lid_thickness / 2 * lid_back_normal(theta)
            return _world(frame, local)

        start = contact(theta0)
        up = np.array([0.0, 0.0, 1.0])
        b.place(R, start + APPROACH_STANDOFF_M * (rot @ lid_back_normal(theta0)) + 0.06 * up, self.closure, 0.5,
                contact=False)
        b.place(R, start, self.closure, APPROACH_S)
        for theta in _arc(theta0, 0.0):
            b.place(R, contact(theta), self.closure, 0.2)
        b.hold(self.closure, 0.3)  # a press on the shut lid
        b.place(R, contact(0.0) + 0.10 * up - 0.05 * rot[:, 0], 0.3, 0.5, contact=False)


class CloseMicrowaveHuman(HumanStrategy):
    """A flat hand pushing the door's outer face shut."""

    task_name = "close_microwave"
    hand_point = "palm"
    flexion = FLAT
    description = ("flat hand, palm on the door's outer face at 75 % of its width from the hinge (where a "
                   "push closes a door with little force, inside the handle), mid-height, fingers along the "
                   "door toward the hinge and 30 deg down (the forearm reaching forward and down to a low "
                   "tabletop door), pushing it along its arc until shut, then backing away")
    push_fraction: ClassVar[float] = 0.75
    #: Fingers below the horizontal: the hand continues a forearm that reaches down
    #: from a standing person's shoulder to a door 10 cm above the table.
    finger_tilt_rad: ClassVar[float] = float(np.radians(30.0))
    closure: ClassVar[float] = 0.1

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        from demodiffusion_core.sim.tasks.close_microwave import door_direction, door_outer_normal

        g = task.geometry
        frame = task.microwave_frame(env)
        rot = frame[:3, :3]
        beta0 = task.door_angle(env)
        radius = self.push_fraction * g.door_width
        up = np.array([0.0, 0.0, 1.0])

        side = g.hinge_side  # +1 the microwave's (left) hinge, -1 a door hinged on the right

        def placed(beta: float) -> tuple[np.ndarray, np.ndarray]:
            outer = rot @ door_outer_normal(beta, side)
            edge = rot @ door_direction(beta, side)
            point = _world(frame, g.hinge_local + radius * door_direction(beta, side)
                           + g.door_thickness / 2 * door_outer_normal(beta, side))
            fwd = -np.cos(self.finger_tilt_rad) * edge - np.sin(self.finger_tilt_rad) * up
            return frame_from(fwd, -outer), point

        R0, p0 = placed(beta0)
        b.place(R0, p0 + APPROACH_STANDOFF_M * (rot @ door_outer_normal(beta0, side)), self.closure, 0.5, contact=False)
        b.place(R0, p0, self.closure, APPROACH_S)
        for beta in _arc(beta0, 0.0):
            b.place(*placed(beta), self.closure, 0.2)
        b.hold(self.closure, 0.3)
        R, p = placed(0.0)
        b.place(R, p + 0.08 * (rot @ door_outer_normal(0.0, side)) + 0.03 * up, 0.3, 0.5, contact=False)


class DragBasketHuman(HumanStrategy):
    """Fingers hooked over the right wall from inside, pulling the basket right."""

    task_name = "drag_basket"
    hand_point = "hook"
    flexion = HOOK
    description = ("fingers hooked over the middle of the basket's right wall from inside, the crook of the "
                   "fingers on the rim's inner edge, palm over the rim, pulling the basket 20 cm to the right "
                   "on the table, then opening the hook and lifting away")
    below_rim_m: ClassVar[float] = 0.0
    tilt_rad: ClassVar[float] = float(np.radians(35.0))

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        g = task.geometry
        pose = env.body_pose("basket")
        rot = pose[:3, :3]
        right = np.asarray(task.drag_direction, float)  # the basket's: the robot's right; a variant's own
        drag = float(task.drag_distance)  # 20 cm for the basket
        name, centre, size, normal = max(g.walls(), key=lambda w: float((rot @ w[3]) @ right))
        outward = rot @ normal
        inward = -outward
        top = _world(pose, centre + np.array([0.0, 0.0, size[2] / 2]))
        contact = top + inward * (g.wall / 2) - np.array([0.0, 0.0, self.below_rim_m])
        down = np.array([0.0, 0.0, -1.0])
        fwd = np.cos(self.tilt_rad) * inward + np.sin(self.tilt_rad) * down
        R = frame_from(fwd, down)
        b.place(R, contact + 0.08 * -down, 0.2, 0.5, contact=False)
        b.place(R, contact, 0.2, APPROACH_S)
        b.hold(0.8, FINGER_MOTION_S)
        b.place(R, contact + drag * right, 0.8, 0.5)
        b.hold(0.2, FINGER_MOTION_S)
        b.place(R, contact + drag * right + 0.10 * -down, 0.3, 0.5, contact=False)


class WipeTableHuman(HumanStrategy):
    """A flat palm on the tissue, wiping it across the table."""

    task_name = "wipe_table"
    hand_point = "palm"
    flexion = FLAT
    description = ("flat hand, palm centre on the tissue's centre, fingers pointing forward turned 15 deg "
                   "inward, wiping it 20 cm to the right in one stroke, then lifting")
    yaw_rad: ClassVar[float] = float(np.radians(15.0))

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        pose = env.body_pose("tissue")
        contact = pose[:3, 3] + np.array([0.0, 0.0, task.geometry.size[2] / 2])
        stroke = np.asarray(task.stroke, float)  # the tissue's: 20 cm to the robot's right; a variant's own
        R = frame_from(np.array([np.cos(self.yaw_rad), np.sin(self.yaw_rad), 0.0]), np.array([0.0, 0.0, -1.0]))
        up = np.array([0.0, 0.0, 1.0])
        b.place(R, contact + 0.08 * up, 0.05, 0.5, contact=False)
        b.place(R, contact, 0.05, APPROACH_S)
        b.place(R, contact + stroke, 0.05, 0.5)
        b.place(R, contact + stroke + 0.10 * up, 0.3, 0.5, contact=False)


class PickBearHuman(HumanStrategy):
    """A whole-hand grasp around the doll's neck, as around a bottle, lifting it."""

    task_name = "pick_bear"
    hand_point = "power"
    flexion = POWER
    description = ("whole-hand grasp around the bear's neck as around a bottle: the palm on the neck's right "
                   "side (robot's right), fingers forward wrapping round it until they touch it, thumb up (the "
                   "neck's axis across the palm); lifting it 15 cm and holding it there")
    lift_m: ClassVar[float] = 0.15

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        pose = env.body_pose("bear")
        radius = task.geometry.neck_radius
        axis = pose[:3, 3] + pose[:3, 2] * task.geometry.neck_z
        up = np.array([0.0, 0.0, 1.0])
        into = np.array([0.0, 1.0, 0.0])  # the palm faces +y: the right hand comes from the neck's -y side
        ulnar = -up  # thumb up, the neck's axis across the palm
        R = np.column_stack([np.cross(ulnar, into), ulnar, into])  # fingers forward (+x)
        neck = axis - radius * into  # the neck's surface the palm touches
        closure = power_closure(b.shape, b.flexion, radius)
        b.place(R, neck - 0.10 * into + 0.05 * up, 0.1, 0.5, contact=False)
        b.place(R, neck, 0.1, APPROACH_S)
        b.hold(closure, FINGER_MOTION_S)
        b.place(R, neck + self.lift_m * up, closure, 0.5)
        b.hold(closure, 1.0)


class PickPlaceHuman(HumanStrategy):
    """Shared by the pinch tasks: pinch, lift, carry, lower (or slide), release."""

    hand_point = "pinch"
    flexion = PINCH
    #: The finger tips the thumb closes against (their mean): the index for a pinch.
    finger_tips: ClassVar[tuple[int, ...]] = (8,)
    lift_m: ClassVar[float] = 0.12
    release_gap_m: ClassVar[float] = 0.005

    def pinch(self, b: HandPlanBuilder, grasp: np.ndarray, closing: np.ndarray, approach: np.ndarray, width: float,
              carry: np.ndarray, place_drop: float = 0.0, lift: float | None = None,
              hold_s: float | None = None, row: np.ndarray | None = None) -> None:
        """Pinch at `grasp` across `closing` (thumb -> index), the wrist back along
        `approach`; lift by `lift` (default `lift_m`; 0 slides the object on the table),
        move by `carry` (xy), lower by `place_drop` relative to where it was lifted from,
        release, retreat. With `hold_s`, the hand instead keeps the object lifted (and
        carried) for that many seconds and the plan ends there (a pick). With `row` (a
        grasp on several fingers, of an object the thumb may hold from either side), the
        finger tips' row (index tip -> little tip) is turned along `row` instead, and the
        approach follows from the hand: of the two senses of `closing` and of `row`, the
        pair that puts the wrist nearest `approach`."""
        lift_m = self.lift_m if lift is None else lift
        tips = self.finger_tips
        c = pinch_closure(b.shape, b.flexion, width, tips)
        kp = palm_frame_keypoints(c, b.shape, b.flexion)
        gap, reach = kp[list(tips)].mean(axis=0) - kp[4], HAND_POINTS[self.hand_point](kp) - kp[0]
        if row is None:
            R = align(gap, closing, reach, approach)
        else:
            senses = [(sc, sr) for sc in (1.0, -1.0) for sr in (1.0, -1.0)]  # of closing, of row
            R = max((align(gap, sc * np.asarray(closing, float), kp[20] - kp[8], sr * np.asarray(row, float))
                     for sc, sr in senses), key=lambda rot: float((rot @ reach) @ approach))
        up = np.array([0.0, 0.0, 1.0])
        open_c = pinch_closure(b.shape, b.flexion, width + 0.04, tips)  # pre-shaped 4 cm wider than the object
        b.place(R, grasp + 0.10 * up, open_c, 0.5, contact=False)
        b.place(R, grasp, open_c, APPROACH_S)
        b.hold(c, FINGER_MOTION_S)
        if lift_m > 0:
            lifted = grasp + lift_m * up
            b.place(R, lifted, c, 0.5)
            b.place(R, lifted + carry, c, 0.5)
            if hold_s is not None:
                b.hold(c, hold_s)
                return
            placed = lifted + carry - (lift_m - place_drop) * up
            b.place(R, placed, c, APPROACH_S)
        else:
            placed = grasp + carry + place_drop * up
            b.place(R, placed, c, 0.5)
        b.hold(open_c, FINGER_MOTION_S)
        b.place(R, placed + 0.10 * up, 0.3, 0.5, contact=False)


class BowlOnStoveHuman(PickPlaceHuman):
    """A pinch on the near rim (thumb inside), carried to the stove."""

    task_name = "bowl_on_stove"
    description = ("pinch on the bowl's near rim, thumb inside and index outside, 1.5 cm below the rim, the "
                   "wrist above and in front; lift 12 cm, carry over the stove's centre, set it down and "
                   "let go, then lift the hand")
    below_rim_m: ClassVar[float] = 0.015

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        bowl = env.body_pose("bowl")
        toward = np.array([-1.0, 0.0, 0.0])
        # The wall point nearest the person: on the rim circle, toward -x.
        radial = toward - (toward @ bowl[:3, 2]) * bowl[:3, 2]
        radial /= np.linalg.norm(radial)
        rim = bowl[:3, 3] + radial * task.bowl.wall_radius + bowl[:3, 2] * (task.bowl.height - self.below_rim_m)
        approach = -np.array([0.0, 0.0, 1.0]) - 0.6 * radial  # wrist above and outside the rim
        stove = task.stove_top_centre(env)
        carry = np.zeros(3)
        carry[:2] = stove[:2] - bowl[:2, 3]
        drop = stove[2] - bowl[2, 3] + self.release_gap_m
        self.pinch(b, rim, radial, approach, task.bowl.wall, carry, drop)


class BananaOnPlateHuman(PickPlaceHuman):
    """A prismatic grasp across the banana's middle (the thumb on one side, the four
    fingers' pads on the other), carried to the plate.

    Not a thumb-index tip pinch: with a pinch's thumb-index gap at the banana's width,
    the paper's all-fingers |B - C| of this hand model is 72 mm, above the 64 mm that
    closes the Panda gripper, and a real tip pinch, its other fingers tucked into the
    palm, is further still (docs/human-model.md). The paper's kinematic retargeting
    closed the gripper on its people's banana grasps (70 % success, Table I), so they
    held it with the fingers against the thumb: the grasp taxonomy's prismatic
    four-finger grasp, used for thin elongated objects."""

    task_name = "banana_on_plate"
    hand_point = "thumb_fingers"
    flexion = PRISMATIC
    finger_tips = (8, 12, 16, 20)
    description = ("prismatic grasp across the banana's middle from above: the thumb on one side, the four "
                   "fingers' pads on the other, the wrist behind it (toward the person) at 30 deg from "
                   "vertical; lift 12 cm, carry over the plate's centre, set it down and let go, then lift "
                   "the hand")
    tilt_rad: ClassVar[float] = float(np.radians(30.0))

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        pose = env.body_pose("banana")
        r = task.banana.radius
        centre = pose[:3, 3] + pose[:3, 2] * r
        closing = pose[:3, 1]
        approach = np.array([np.sin(self.tilt_rad), 0.0, -np.cos(self.tilt_rad)])
        plate = task.plate_top_centre(env)
        carry = np.zeros(3)
        carry[:2] = plate[:2] - pose[:2, 3]
        drop = plate[2] - pose[2, 3] + self.release_gap_m
        self.pinch(b, centre, closing, approach, 2 * r, carry, drop, row=pose[:3, 0])


class IronRightHuman(PickPlaceHuman):
    """A thumb-fingers clamp on the sides of the iron's handle, sliding it onto the
    curtain on the table."""

    task_name = "iron_right"
    description = ("thumb on one side of the iron's handle and the fingers on the other (the handle is a "
                   "closed block: nothing to reach under), at 60 % of its height, the wrist above and behind "
                   "(30 deg from vertical); sliding the iron on the table onto the curtain's centre, then "
                   "letting go and lifting")
    tilt_rad: ClassVar[float] = float(np.radians(30.0))
    grip_height: ClassVar[float] = 0.6

    def build(self, task: Task, env: TaskEnv, b: HandPlanBuilder) -> None:
        g = task.geometry
        pose = env.body_pose("iron")
        grip = _world(pose, np.array([0.0, 0.0, g.base[2] + self.grip_height * g.handle[2]]))
        approach = np.array([np.sin(self.tilt_rad), 0.0, -np.cos(self.tilt_rad)])
        shift = np.zeros(3)
        shift[:2] = task.goal_position(env)[:2] - pose[:2, 3]
        self.pinch(b, grip, pose[:3, 1], approach, g.handle[1], shift, lift=0.0)


def _arc(start: float, end: float) -> list[float]:
    """Angles from start (exclusive) to end (inclusive) in steps of at most ARC_STEP_RAD."""
    n = max(1, int(np.ceil(abs(start - end) / ARC_STEP_RAD - 1e-9)))
    return [float(v) for v in np.linspace(start, end, n + 1)[1:]]


#: Task name -> its human strategy (the eight paper tasks).
STRATEGIES: dict[str, type[HumanStrategy]] = {
    s.task_name: s for s in (CloseLaptopHuman, CloseMicrowaveHuman, DragBasketHuman, WipeTableHuman,
                             IronRightHuman, PickBearHuman, BowlOnStoveHuman, BananaOnPlateHuman)
}


def strategy_for(task: Task | str) -> HumanStrategy | None:
    """The human strategy of a task (or a paper task's name), or None for a task
    without one (a test's toy task).

    A paper task has its own (`STRATEGIES`); a variant of the generalist skill family
    (`sim.skills`) gets its skill's (`sim.skills.person.SKILL_STRATEGIES`): a person
    closes a chest's lid as a laptop's, wipes with a sponge as with a tissue."""
    if isinstance(task, str):
        cls = STRATEGIES.get(task)
        return cls() if cls is not None else None
    skill = getattr(task, "skill", None)
    if skill is None:
        return strategy_for(task.name)
    from demodiffusion_core.sim.skills.person import SKILL_STRATEGIES

    cls = SKILL_STRATEGIES.get(skill)
    return cls() if cls is not None else None
