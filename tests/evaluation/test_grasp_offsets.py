"""bench.grasp_offsets: where the gripper closes, in the object's start frame."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from bench.grasp_offsets import LimitLog, grasp_record, run
from tests.policy.conftest import train_tiny_policy


def _pose(yaw: float, xyz) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = xyz
    return pose


def test_the_close_is_read_in_the_objects_start_frame() -> None:
    start = _pose(np.pi / 2, (0.5, 0.0, 0.0))  # the object's x axis along world +y
    path = np.array([[0.5, 0.0, 0.3], [0.5, 0.0, 0.2], [0.48, 0.03, 0.1], [0.48, 0.03, 0.1]])
    end = _pose(np.pi / 2, (0.5, -0.2, 0.0))
    end[:3, :3] = end[:3, :3] @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # tipped 90 deg about its x
    r = grasp_record(7, "kinematic", True, np.array([0.0, 0.0, 1.0]), path, start, end)
    assert r.close_step == 2
    np.testing.assert_allclose(r.tcp_at_close, [0.03, 0.02, 0.1], atol=1e-12)  # world (-0.02, +0.03) -> object (+0.03, +0.02)
    np.testing.assert_allclose(r.moved, [0.0, -0.2, 0.0], atol=1e-12)
    assert r.tilt_deg == pytest.approx(90.0)
    never = grasp_record(7, "kinematic", False, np.zeros(3), path, start, start)
    assert never.close_step is None and never.tcp_at_close is None and never.tilt_deg == pytest.approx(0.0)
    assert never.limit_steps == {}


class _FakeEnv:
    """Reports, step by step, the limits its safety layer applied; counts its other calls."""

    def __init__(self, reports) -> None:
        self._reports = iter(reports)
        self.robot = SimpleNamespace(safety=SimpleNamespace(last_report=None))
        self.resets = 0

    def reset(self, q):
        self.resets += 1
        return "obs"

    def step(self, action):
        self.robot.safety.last_report = SimpleNamespace(limited=next(self._reports))
        return "obs"


def test_the_limit_log_counts_the_steps_each_limit_changed() -> None:
    env = _FakeEnv([(), ("joint_limit",), ("velocity", "joint_limit"), ("workspace",)])
    log = LimitLog(env)
    assert log.reset(None) == "obs" and env.resets == 1  # everything else is the wrapped env's
    for _ in range(4):
        log.step(np.zeros(8))
    assert dict(log.counts) == {"joint_limit": 2, "velocity": 1, "workspace": 1}


@pytest.mark.slow
def test_runs_both_methods_per_scene(tmp_path, monkeypatch) -> None:
    _, policy = train_tiny_policy(tmp_path)
    monkeypatch.setattr("demodiffusion_core.policy.remote.open_policy", lambda checkpoint: policy)
    r = run("iron_right", 1, 900000, 0.4, 8, None)
    assert r["object"] == "iron" and [e["method"] for e in r["episodes"]] == ["kinematic", "demodiffusion"]
    kinematic = r["episodes"][0]
    assert all(set(e["limit_steps"]) <= {"velocity", "acceleration", "joint_limit", "workspace", "tcp_speed"}
               for e in r["episodes"])
    # the person's demo closes on the iron's handle from above: beside its centre, above its body
    assert kinematic["close_step"] is not None and 0.05 < kinematic["tcp_at_close"][2] < 0.15
    assert np.linalg.norm(kinematic["tcp_at_close"][:2]) < 0.08
