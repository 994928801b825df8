"""A test-only task: pick up a 4 cm box. Registered per test with monkeypatch, so the
simulation CLI and dataset can be tested before (and independently of) the real tasks.

It lives in an importable module so that worker processes (spawned, see
`demodiffusion_core.sim.episodes`) can unpickle it.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.sim.distractors import sample_distractors
from demodiffusion_core.sim.scene import add_free_box
from demodiffusion_core.sim.task import Keyframe, Layout, Placement, Task


class PickBox(Task):
    name = "pick_box"
    prompt = "pick up the box"
    success_rule = "box above 10 cm"
    episode_seconds = 8.0

    def nominal_layout(self) -> Layout:
        return Layout((Placement("box", (0.5, 0.0, 0.02)),))

    def sample_layout(self, rng, *, spread=1.0, distractors=0) -> Layout:
        xy = np.array([0.5, 0.0]) + rng.uniform(-0.05, 0.05, 2) * spread
        return Layout((Placement("box", (xy[0], xy[1], 0.02), rng.uniform(-0.5, 0.5)),),
                      sample_distractors(rng, distractors, [xy]))

    def additions(self, layout):
        p = layout.placement("box")
        quat = (np.cos(p.yaw / 2), 0, 0, np.sin(p.yaw / 2))
        return [lambda spec, cfg: add_free_box(spec, "box", (0.04, 0.04, 0.04), p.pos, mass=0.05, quat_wxyz=quat)]

    def object_state(self, env) -> np.ndarray:
        pose = env.body_pose("box")
        return np.concatenate([pose[:3, 3], env.body_quat_wxyz("box"), pose[:3, 3], [0.0]])

    def is_success(self, env) -> bool:
        return env.body_pose("box")[2, 3] > 0.10

    def expert_plan(self, env) -> list[Keyframe]:
        box = env.body_pose("box")
        p = box[:3, 3]
        yaw = np.arctan2(box[1, 0], box[0, 0])
        rot = np.array([[np.cos(yaw), np.sin(yaw), 0], [np.sin(yaw), -np.cos(yaw), 0], [0, 0, -1]])

        def pose(z: float) -> np.ndarray:
            m = np.eye(4)
            m[:3, :3] = rot
            m[:3, 3] = [p[0], p[1], z]
            return m

        return [Keyframe(pose(0.15), 0, 2.0), Keyframe(pose(0.02), 0, 1.5), Keyframe(pose(0.02), 1, 0.7),
                Keyframe(pose(0.25), 1, 1.5)]


class BrokenExpert(PickBox):
    """Like PickBox, but its expert raises: how a failing episode is reported."""

    name = "broken_expert"

    def expert_plan(self, env) -> list[Keyframe]:
        raise RuntimeError("this expert always fails")
