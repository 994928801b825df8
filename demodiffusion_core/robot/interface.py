"""The robot interface the closed-loop executor talks to.

The MuJoCo `TaskEnv` implements it today; a real robot must fit behind the same
methods. Whatever the policy outputs, the implementation enforces the joint position,
joint velocity and workspace limits (see `sim.robot.SimRobot.step`).
"""
from __future__ import annotations

from typing import Protocol

import numpy as np


class RobotState(Protocol):
    """Proprioception: q (7,) rad, dq (7,) rad/s, gripper_opening in [0, 1] (1 open),
    tcp_pose (4, 4) in the robot base frame."""

    q: np.ndarray
    dq: np.ndarray
    gripper_opening: float
    tcp_pose: np.ndarray


class EnvObservation(Protocol):
    """What the executor reads each step: `robot`, `object_state` (11,), `prompt`."""

    robot: RobotState
    object_state: np.ndarray
    prompt: str


class RobotEnvironment(Protocol):
    """reset(q) puts the arm at q (7,) and returns the first observation; step(action)
    applies one DROID action (8,) for one control period; success() reports the task
    check (a real robot: the operator's verdict)."""

    def reset(self, q: np.ndarray | None = None) -> EnvObservation: ...

    def step(self, action: np.ndarray) -> EnvObservation: ...

    def success(self) -> bool: ...
