"""DROID actions and the retargeted action chunk built from the robot's current state."""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.actions import chunk_from_state, integrate, to_droid_actions
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.model import HOME_Q
from demodiffusion_core.types import JointTrajectory


@pytest.fixture(scope="module")
def solver() -> IKSolver:
    return IKSolver()


def test_droid_actions_are_clipped_finite_differences(solver) -> None:
    t = np.arange(6) / 15.0
    q = HOME_Q + np.outer(np.arange(6), [0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5])  # joint 7 too fast
    g = np.array([0, 0, 0.5, 1, 1, 1.0])
    chunk = to_droid_actions(JointTrajectory(q, t, 15.0), g, solver.model.limits)
    assert chunk.actions.shape == (6, 8)
    np.testing.assert_allclose(chunk.joint_velocities[:-1, 0], 0.15)
    np.testing.assert_allclose(chunk.joint_velocities[:-1, 6], 2.61)  # 7.5 rad/s clipped to the limit
    np.testing.assert_allclose(chunk.joint_velocities[-1], 0.0)
    np.testing.assert_allclose(chunk.gripper, g)
    with pytest.raises(ValidationError, match="gripper_closing"):
        to_droid_actions(JointTrajectory(q, t, 15.0), g[:3], solver.model.limits)


def test_chunk_from_state_follows_reachable_targets(solver) -> None:
    H = 10
    q_path = HOME_Q + np.outer(np.arange(1, H + 1), [0.02, -0.01, 0.015, 0.02, -0.02, 0.01, 0.03])
    poses = solver.model.fk(q_path)
    chunk = chunk_from_state(solver, HOME_Q, poses, np.linspace(0, 1, H), rate_hz=15.0)
    assert chunk.actions.shape == (H, 8)
    reached = solver.model.fk(integrate(HOME_Q, chunk)[1:])
    np.testing.assert_allclose(reached[:, :3, 3], poses[:, :3, 3], atol=1e-4)
    np.testing.assert_allclose(chunk.gripper, np.linspace(0, 1, H))


def test_chunk_from_state_respects_velocity_limits(solver) -> None:
    """A target far from the current state: the chunk moves toward it at most at the limits."""
    q_far = HOME_Q + np.array([1.0, 0.3, -0.8, 0.5, 1.0, -0.5, 1.2])
    poses = np.repeat(solver.model.fk(q_far)[None], 4, axis=0)
    chunk = chunk_from_state(solver, HOME_Q, poses, np.zeros(4), rate_hz=15.0, velocity_scale=0.5)
    vmax = 0.5 * solver.model.limits.velocity
    assert np.all(np.abs(chunk.joint_velocities) <= vmax + 1e-12)
    assert np.isclose(np.abs(chunk.joint_velocities).max(axis=0), vmax).any()
    # it does move toward the target: the TCP gets closer at every step
    tcp = solver.model.fk(integrate(HOME_Q, chunk))[:, :3, 3]
    dist = np.linalg.norm(tcp - solver.model.fk(q_far)[:3, 3], axis=1)
    assert np.all(np.diff(dist) < 0)


def test_chunk_from_state_starts_from_current_joints_not_the_demo(solver) -> None:
    """Same targets, two different current states: two different chunks, same goal."""
    poses = solver.model.fk(HOME_Q + 0.05)[None]
    a = chunk_from_state(solver, HOME_Q, poses, np.zeros(1))
    b = chunk_from_state(solver, HOME_Q + 0.02, poses, np.zeros(1))
    assert not np.allclose(a.joint_velocities, b.joint_velocities)
    for q0, c in ((HOME_Q, a), (HOME_Q + 0.02, b)):
        np.testing.assert_allclose(solver.model.fk(integrate(q0, c)[-1])[:3, 3], poses[0, :3, 3], atol=1e-4)


@pytest.mark.parametrize(
    "q_now, poses, grip, match",
    [
        (np.full(7, np.nan), np.eye(4)[None], np.zeros(1), "q_now"),
        (np.zeros(6), np.eye(4)[None], np.zeros(1), "q_now"),
        (HOME_Q, np.eye(4), np.zeros(1), "tcp_poses"),
        (HOME_Q, np.zeros((0, 4, 4)), np.zeros(0), "tcp_poses"),
        (HOME_Q, np.eye(4)[None], np.zeros(2), "gripper_closing"),
    ],
)
def test_chunk_from_state_rejects_bad_input(solver, q_now, poses, grip, match) -> None:
    with pytest.raises(ValidationError, match=match):
        chunk_from_state(solver, q_now, poses, grip)
