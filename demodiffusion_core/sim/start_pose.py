"""Where an expert episode's arm starts: the ready posture, or a posture drawn around it.

A policy trained only on episodes that start at the ready posture has never seen the
arm anywhere else before the task begins, and DemoDiffusion starts the robot at the IK
of a demonstration's first retargeted pose. Measured on the eight paper tasks' person-
like demos (`docs/human-model.md`): that pose lies 11-12 cm from the ready TCP, mostly
below it (z -9 to -12 cm), turned 30-165 degrees from it, with joint 7 at 0.1-0.3 or
2.5-2.9 rad (its limit is 2.90) against the ready 0.79 and joint 4 at -2.84 to -2.92;
the real release demo's first pose is 9 cm from it. A prior trained on the paper tasks
themselves succeeded in 0 of 24 base-policy episodes from those starts and in 50-83 %
of the same scenes from the ready posture (README "Results", "Start states").

`StartRegion` is a box around the ready TCP sized to hold those starts with margin;
`sample_start_q` draws one posture in it, scaled by `spread` (0: the ready posture).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.model import HOME_Q


@dataclass(frozen=True)
class StartRegion:
    """A start region at spread 1, relative to the ready posture's TCP pose.

    Attributes:
        position_low, position_high: (3,) metres, the box of TCP offsets in the robot
            base frame (x forward, z up).
        yaw_deg: largest turn about the TCP's approach axis (joint 7's own axis), degrees.
        tilt_deg: largest tilt of the approach axis away from straight down, degrees.
        max_pose_error: a drawn pose the IK does not reach within this log-error norm is
            drawn again.
        attempts: draws before giving up with an error.
    """

    position_low: tuple[float, float, float] = (-0.10, -0.12, -0.15)
    position_high: tuple[float, float, float] = (0.10, 0.12, 0.05)
    yaw_deg: float = 150.0
    tilt_deg: float = 45.0
    max_pose_error: float = 1e-3
    attempts: int = 20


def sample_start_q(solver: IKSolver, rng: np.random.Generator, spread: float,
                   region: StartRegion | None = None) -> np.ndarray:
    """Joints (7,) of a start posture drawn in `region` scaled by `spread`.

    Args:
        solver: the Panda IK (its model gives the ready TCP pose).
        rng: the episode's own generator (so a seed gives one start).
        spread: scale of the region, >= 0; 0 returns the ready posture.
        region: the region at spread 1 (default `StartRegion()`).

    Raises:
        ValidationError: a negative spread, or no reachable posture in `attempts` draws.
    """
    if not spread >= 0.0:
        raise ValidationError(f"start_spread: {spread}, expected a scale >= 0 (0: the ready posture)")
    if spread == 0.0:
        return HOME_Q.copy()
    region = region or StartRegion()
    ready = solver.model.fk(HOME_Q)
    low, high = np.asarray(region.position_low), np.asarray(region.position_high)
    for _ in range(region.attempts):
        offset = spread * rng.uniform(low, high)
        yaw = np.radians(spread * region.yaw_deg) * rng.uniform(-1.0, 1.0)
        heading = rng.uniform(0.0, 2.0 * np.pi)
        tilt = np.radians(spread * region.tilt_deg) * np.sqrt(rng.uniform())
        # Tilt about a horizontal axis of the base frame, then turn about the tilted approach axis.
        tilt_rot = Rotation.from_rotvec(tilt * np.array([np.cos(heading), np.sin(heading), 0.0]))
        target = np.eye(4)
        target[:3, :3] = tilt_rot.as_matrix() @ ready[:3, :3] @ Rotation.from_rotvec([0.0, 0.0, yaw]).as_matrix()
        target[:3, 3] = ready[:3, 3] + offset
        seed = HOME_Q.copy()
        seed[6] += yaw  # joint 7 turns the hand about its approach axis
        q, err = solver.solve(target, seed)
        if err < region.max_pose_error:
            return q
    raise ValidationError(f"start_spread {spread}: no reachable start posture in {region.attempts} draws")
