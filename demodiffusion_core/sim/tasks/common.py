"""Helpers shared by the task modules: frames, grasp poses, contact tests, argument checks.

Conventions (as in `demodiffusion_core.sim.task`): metres, radians, seconds; the world
frame is the robot base frame, z up; "right" is the robot's right looking along +x
from its base (world -y). Poses are (4, 4) homogeneous transforms; quaternions are
(w, x, y, z).

Only what several tasks use the same way lives here; each task's own geometry,
parameters and success rule stay in its module.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.scene import PANDA_BODY_PREFIX
from demodiffusion_core.sim.task import Keyframe, Layout, TaskEnv

#: (3,) unit vector of the robot's right in the world (= robot base) frame: world -y.
RIGHT = np.array([0.0, -1.0, 0.0])


# ---------------------------------------------------------------------- frames


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) unit quaternion of a turn by `yaw` radians about z."""
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) rotation matrix of a turn by `yaw` radians about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def body_yaw(pose: np.ndarray) -> float:
    """Heading (radians, in (-pi, pi]) of a (4, 4) pose's x axis about world z."""
    return float(np.arctan2(pose[1, 0], pose[0, 0]))


def place_xy(local: np.ndarray, xy: Sequence[float] | np.ndarray, yaw: float) -> np.ndarray:
    """(n, 2) world (x, y), metres, of points given as (n, 2) `local` (x, y) in a frame
    whose origin is at `xy` (2,) and which is turned by `yaw` radians about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return xy + local @ np.array([[c, s], [-s, c]])


def rectangle_corners(xy: Sequence[float] | np.ndarray, yaw: float, half_x: float, half_y: float) -> np.ndarray:
    """(4, 2) world (x, y) corners, metres, in order (+x+y, -x+y, -x-y, +x-y in the
    rectangle's frame), of a rectangle centred at `xy` (2,), turned by `yaw` radians,
    with half-sizes `half_x`, `half_y` along its own axes."""
    local = np.array([[half_x, half_y], [-half_x, half_y], [-half_x, -half_y], [half_x, -half_y]])
    return place_xy(local, xy, yaw)


def grid_points(lo: np.ndarray, hi: np.ndarray, step: float = 0.04) -> list[tuple[float, float]]:
    """(x, y) points, metres, of a grid with spacing `step` from the (2,) corner `lo`
    up to (and including, within 1e-9) the (2,) corner `hi`."""
    xs = np.arange(lo[0], hi[0] + 1e-9, step)
    ys = np.arange(lo[1], hi[1] + 1e-9, step)
    return [(float(x), float(y)) for x in xs for y in ys]


def placement_position(env: TaskEnv, name: str) -> np.ndarray:
    """(3,) world position, metres, of the reference point of `env.layout`'s placement
    `name` at the start of the episode: its `pos` with the table top's height added."""
    p = env.layout.placement(name).pos
    return np.array([p[0], p[1], env.scene_config.table.top_z + p[2]])


# ---------------------------------------------------------------------- expert


def top_down_pose(pos: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 4) TCP pose at `pos` (3,), metres, pointing down (TCP z = -world z), with its
    x axis at `yaw` radians about world z.

    The fingers close along the TCP y axis. A two-finger grasp is symmetric under a
    half turn, so the yaw is wrapped to [-pi/2, pi/2), nearest the ready posture.
    """
    yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]]
    pose[:3, 3] = pos
    return pose


def hinge_sweep_plan(
    contact_tcp: Callable[[float, float], np.ndarray],
    start_angle: float,
    end_angle: float,
    *,
    approach_gap: float,
    approach_height: float,
    press_depth: float,
    sweep_speed: float,
) -> list[Keyframe]:
    """Keyframes that push a hinged panel (a lid, a door) from `start_angle` to
    `end_angle`, radians, with the gripper closed throughout.

    Args:
        contact_tcp: (angle rad, gap m) -> (4, 4) TCP pose whose fingers are `gap`
            outside the panel's pushed face at that hinge angle (negative: pressing in).
        start_angle: the panel's angle now.
        end_angle: the angle the sweep ends at.
        approach_gap: clearance outside the face on the way down, metres.
        approach_height: how far above the first contact pose the approach starts, metres.
        press_depth: how far into the face the fingers are commanded while sweeping, metres.
        sweep_speed: angular speed of the sweep, rad/s (each step takes at least 0.3 s).

    Returns:
        Above the first contact (2.5 s), down beside the face (1.2 s), pressing on it
        (0.6 s), then the sweep in equal steps of at most 20 degrees; the last keyframe
        is at `end_angle`. The caller adds how the hand lets go and leaves.
    """
    start = contact_tcp(start_angle, approach_gap)
    above = start.copy()
    above[2, 3] += approach_height
    plan = [
        Keyframe(above, 1.0, 2.5),
        Keyframe(start, 1.0, 1.2),
        Keyframe(contact_tcp(start_angle, -press_depth), 1.0, 0.6),
    ]
    steps = max(1, int(np.ceil((start_angle - end_angle) / np.radians(20.0))))
    for angle in np.linspace(start_angle, end_angle, steps + 1)[1:]:
        duration = max(0.3, (start_angle - end_angle) / steps / sweep_speed)
        plan.append(Keyframe(contact_tcp(float(angle), -press_depth), 1.0, duration))
    return plan


# ---------------------------------------------------------------------- state


def touches_robot(env: TaskEnv, body: str) -> bool:
    """Whether any geom of `body` is in contact with a robot geom now (is it held or pushed?)."""
    model, data = env.model, env.data
    target = model.body(body).id
    for contact in data.contact[: data.ncon]:
        b1, b2 = model.geom_bodyid[contact.geom1], model.geom_bodyid[contact.geom2]
        if target in (b1, b2):
            other = b2 if b1 == target else b1
            if model.body(other).name.startswith(PANDA_BODY_PREFIX):
                return True
    return False


def rigid_object_state(env: TaskEnv, body: str, goal: np.ndarray) -> np.ndarray:
    """(OBJECT_STATE_DIM,) = (11,) object state of a task without an articulation:
    `body`'s world position (3, metres) and orientation quat_wxyz (4), `goal` (3,
    metres, world frame) and 0.0 for the articulation angle."""
    pos = env.body_pose(body)[:3, 3]
    return np.concatenate([pos, env.body_quat_wxyz(body), goal, [0.0]])


# ---------------------------------------------------------------------- checks


def check_rng(rng: object) -> None:
    """Raise ValidationError unless `rng` is a numpy.random.Generator."""
    if not isinstance(rng, np.random.Generator):
        raise ValidationError(f"rng: {type(rng).__name__}, expected a numpy.random.Generator")


def check_spread(spread: float, max_spread: float | None = None) -> None:
    """Raise ValidationError unless `spread` (the placement-region scale) is finite and
    >= 0, and, where `max_spread` is given, at most that."""
    if max_spread is None:
        if not (np.isfinite(spread) and spread >= 0):
            raise ValidationError(f"spread: {spread}, expected a finite number >= 0")
    elif not (np.isfinite(spread) and 0 <= spread <= max_spread):
        raise ValidationError(f"spread: {spread}, expected a number in [0, {max_spread}]")


def check_distractor_count(distractors: int) -> None:
    """Raise ValidationError unless `distractors` is an int (numpy integers included,
    bools not) >= 0."""
    if isinstance(distractors, bool) or not isinstance(distractors, (int, np.integer)) or distractors < 0:
        raise ValidationError(f"distractors: {distractors!r}, expected a whole number >= 0")


def whole_distractor_count(distractors: float) -> int:
    """`distractors` as an int; raise ValidationError unless it equals its int value
    and is >= 0.

    More lenient than `check_distractor_count`: it also takes whole floats (2.0) and
    bools (the articulated tasks' historical behaviour).
    """
    if int(distractors) != distractors or distractors < 0:
        raise ValidationError(f"distractors: {distractors}, expected a whole number >= 0")
    return int(distractors)


def check_sampling_args(spread: float, distractors: int, *, max_spread: float | None = None) -> None:
    """`check_spread(spread, max_spread)`, then `check_distractor_count(distractors)`."""
    check_spread(spread, max_spread)
    check_distractor_count(distractors)


def check_layout_objects(layout: Layout, expected: Sequence[str], task: str) -> None:
    """Raise ValidationError unless the layout places exactly the task's objects
    (`expected`, in any order)."""
    names = [p.name for p in layout.objects]
    if sorted(names) != sorted(expected):
        raise ValidationError(f"layout.objects: {names}, expected exactly {list(expected)} for task {task!r}")

