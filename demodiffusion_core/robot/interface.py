"""The robot interface the closed-loop executor talks to.

Two environments implement it: the MuJoCo `sim.task.TaskEnv` and the real Franka
`robot.franka.FrankaRobot`. Whatever the policy outputs, every action passes the one
safety layer (`robot.safety.SafetyLayer`: joint position, velocity, acceleration,
workspace and TCP-speed limits, the e-stop, the watchdog) before it reaches either.

`POLICY_CAMERAS` names the views a policy observes (DROID: one exterior camera and the
wrist camera); the simulator's scene carries cameras of these names, and a real robot
setup names its cameras the same way.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

#: Cameras the policy sees (DROID: one exterior view and the wrist view).
POLICY_CAMERAS: tuple[str, ...] = ("exterior", "wrist")


class RobotState(Protocol):
    """Proprioception: q (7,) rad, dq (7,) rad/s, gripper_opening in [0, 1] (1 open),
    tcp_pose (4, 4) in the robot base frame."""

    q: np.ndarray
    dq: np.ndarray
    gripper_opening: float
    tcp_pose: np.ndarray


class EnvObservation(Protocol):
    """What the executor reads each step: `robot`, `object_state` (11,), `prompt`.
    A real robot measures no object state: its `object_state` is NaN."""

    robot: RobotState
    object_state: np.ndarray
    prompt: str


class RobotEnvironment(Protocol):
    """reset(q) puts the arm at q (7,) and returns the first observation (a real robot
    moves there slowly, once the operator confirmed it); step(action) applies one DROID
    action (8,) for one control period; success() reports the task check (a real
    robot: the operator's verdict)."""

    def reset(self, q: np.ndarray | None = None) -> EnvObservation: ...

    def step(self, action: np.ndarray) -> EnvObservation: ...

    def success(self) -> bool: ...
