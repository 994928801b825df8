"""A synthetic teleoperator watched by the simulated capture rig: hand teleop with no hardware.

`SyntheticOperator` is a synthetic human (`sim.human.synthesize_demo`) performing a
task live: from the first read on, its true keypoints follow the demo at the demo's
own pace (interpolated between frames), holding the last pose at the end.
The operator moves its hand the way the gripper should go (the expert plan's human,
`strategy="robot_plan"`), starting at the robot's ready pose as a teleoperator
would. `SimulatedHandCameras` is the `HandSource` of hand teleop in simulation: at each read
the rig's cameras see the operator's keypoints through the synthetic estimator
(pixel noise, outliers, dropouts: `capture.synthetic_views`), stamped with the read
time. `operator_retarget_params` gives the tool offset that maps this human's wrist
to its grasp point, as for recorded synthetic demos.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.capture.synthetic_views import ViewCorruption, synthetic_views
from demodiffusion_core.sim.capture_demo import simulated_capture_rig
from demodiffusion_core.sim.human import HumanDemo, HumanDemoParams, retarget_tool_offset, synthesize_demo
from demodiffusion_core.sim.tasks import make_task
from demodiffusion_core.teleop.hand import LiveViews
from demodiffusion_core.types import RetargetParams


class SyntheticOperator:
    """A synthetic human performing `demo` live (see the module docstring)."""

    def __init__(self, demo: HumanDemo) -> None:
        self.demo = demo
        self._kp = np.asarray(demo.clean_keypoints, dtype=np.float64)
        self._t = np.asarray(demo.hand.timestamps, dtype=np.float64)

    @classmethod
    def for_task(cls, task: str, seed: int = 0, params: HumanDemoParams | None = None) -> "SyntheticOperator":
        """The task's synthetic human, seeded. By default a teleoperator: the clean hand
        model moving its hand as the gripper should move (`strategy="robot_plan"`: the
        expert's plan from the robot's ready pose), not the person's own way of doing
        the task (a demonstrator's hand does not start at the robot's gripper)."""
        return cls(synthesize_demo(make_task(task), params or HumanDemoParams(strategy="robot_plan").clean(),
                                   np.random.default_rng(seed)))

    @property
    def duration_s(self) -> float:
        return float(self._t[-1])

    def keypoints_at(self, t: float) -> np.ndarray:
        """(21, 3) true keypoints `t` seconds after the start (held outside the demo)."""
        i = int(np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._t) - 1))
        if i + 1 >= len(self._t) or t <= self._t[0]:
            return self._kp[i].copy()
        w = (t - self._t[i]) / (self._t[i + 1] - self._t[i])
        return (1 - w) * self._kp[i] + w * self._kp[i + 1]

    def retarget_params(self) -> RetargetParams:
        return operator_retarget_params(self.demo.params)


def operator_retarget_params(params: HumanDemoParams) -> RetargetParams:
    """Retargeting whose tool offset puts the TCP at this human's grasp point."""
    return RetargetParams(tool_offset=tuple(float(v) for v in retarget_tool_offset(params)))


class SimulatedHandCameras:
    """The simulated capture rig watching a `SyntheticOperator` (a `HandSource`).

    Args:
        operator: who is watched; its clock starts at the first read.
        rig: the cameras (default: the scene's four capture cameras, 640x480).
        corruption: the synthetic estimator's errors (default: 1 px noise, 15 %
            outliers, 10 % dropouts).
        rng: the estimator's randomness.
        start_on_first_read: the operator starts performing at the first read; if
            False it rests at its start pose (the robot's ready pose) until `begin`,
            as a person waits with the hand at the robot before pressing the clutch.
    """

    def __init__(self, operator: SyntheticOperator, rig: CameraRig | None = None,
                 corruption: ViewCorruption | None = None, rng: np.random.Generator | None = None,
                 *, start_on_first_read: bool = True) -> None:
        self.operator = operator
        self.rig = rig or simulated_capture_rig()
        self.corruption = corruption or ViewCorruption()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.start_on_first_read = start_on_first_read
        self.start: float | None = None

    def begin(self, now: float) -> None:
        """The operator starts performing now (once)."""
        if self.start is None:
            self.start = now

    def elapsed(self, now: float) -> float:
        return 0.0 if self.start is None else max(0.0, now - self.start)

    def read(self, now: float) -> LiveViews:
        if self.start is None and self.start_on_first_read:
            self.start = now
        kp = self.operator.keypoints_at(self.elapsed(now))
        kp2d, _ = synthetic_views(self.rig, kp[None], self.corruption, self.rng)
        return LiveViews(kp2d.cameras, kp2d.points[:, 0], kp2d.confidence[:, 0], now)
