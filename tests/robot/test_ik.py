"""Panda FK/IK against an independent pinocchio model built from the full URDF."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from demodiffusion_core.demo import flip_about_approach, retarget_to_robot
from demodiffusion_core.hand.io import load_release_npy
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.model import HOME_Q, PandaModel, panda_urdf_path


@pytest.fixture(scope="module")
def solver() -> IKSolver:
    return IKSolver()


@pytest.fixture(scope="module")
def reference_fk():
    """FK of `panda_hand_tcp` on the full 9-dof URDF model (fingers at 0)."""
    model = pin.buildModelFromUrdf(str(panda_urdf_path()))
    data = model.createData()
    fid = model.getFrameId("panda_hand_tcp")

    def fk(q7: np.ndarray) -> np.ndarray:
        q = np.zeros(model.nq)
        q[:7] = q7
        pin.framesForwardKinematics(model, data, q)
        return data.oMf[fid].homogeneous.copy()

    return fk


def random_q(n: int, seed: int, solver: IKSolver, margin: float = 0.2) -> np.ndarray:
    lim = solver.model.limits
    return np.random.default_rng(seed).uniform(lim.lower + margin, lim.upper - margin, (n, 7))


def test_fk_matches_full_urdf_model(solver, reference_fk) -> None:
    for q in random_q(20, 0, solver):
        np.testing.assert_allclose(solver.model.fk(q), reference_fk(q), atol=1e-12)
    assert solver.model.fk(random_q(4, 1, solver)).shape == (4, 4, 4)


def test_limits_are_the_urdf_limits(solver) -> None:
    lim = solver.model.limits
    np.testing.assert_allclose(lim.lower, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    np.testing.assert_allclose(lim.upper, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    np.testing.assert_allclose(lim.velocity, [2.175] * 4 + [2.61] * 3)


def test_ik_reaches_random_reachable_poses(solver, reference_fk) -> None:
    lim = solver.model.limits
    for q_true in random_q(15, 2, solver):
        target = reference_fk(q_true)
        q = solver.solve_first(target)
        reached = reference_fk(q)
        assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) < 1e-4
        angle = np.arccos(np.clip((np.trace(reached[:3, :3].T @ target[:3, :3]) - 1) / 2, -1, 1))
        assert angle < 1e-3
        assert lim.contains(q)


def test_trajectory_ik_tracks_a_joint_path(solver, reference_fk) -> None:
    t = np.linspace(0, 1, 60)
    q_path = HOME_Q + 0.5 * np.sin(2 * np.pi * t)[:, None] * np.array([0.6, 0.3, 0.4, 0.3, 0.5, 0.4, 0.8])
    poses = np.stack([reference_fk(q) for q in q_path])
    result = solver.solve_trajectory(poses, t, 60.0, q_init=q_path[0])
    assert result.reachable.all()
    assert result.position_error.max() < 1e-4 and result.rotation_error.max() < 1e-3
    # warm starts keep one IK branch: no joint jumps between frames
    assert np.abs(np.diff(result.joints.q, axis=0)).max() < 0.2
    fk = np.stack([reference_fk(q) for q in result.joints.q])
    np.testing.assert_allclose(fk[:, :3, 3], poses[:, :3, 3], atol=1e-4)


def test_unreachable_pose_is_flagged_not_raised(solver) -> None:
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.5]
    poses = np.stack([solver.model.fk(HOME_Q), far])
    result = solver.solve_trajectory(poses, np.array([0.0, 1 / 15]), 15.0)
    assert result.reachable.tolist() == [True, False]
    assert result.position_error[1] > 0.5
    assert solver.model.limits.contains(result.joints.q).all()


def test_real_demo_end_to_end(real_demo_path, reference_fk) -> None:
    hand, _ = load_release_npy(real_demo_path)
    demo = retarget_to_robot(hand)
    r, ik = demo.retargeted, demo.ik
    assert r.num_frames == 282 and ik.joints.q.shape == (282, 7)
    for arr in (r.tcp_poses, r.opening, ik.joints.q, demo.actions.actions):
        assert np.all(np.isfinite(arr))
    assert np.all((r.opening >= 0) & (r.opening <= 1))
    # measured on this demo: every frame reachable, sub-millimetre errors
    assert ik.reachable.all()
    assert ik.position_error.max() < 1e-3 and np.degrees(ik.rotation_error.max()) < 0.5
    # the stored TCP poses are what the joints really reach (independent FK)
    for t in range(0, 282, 10):
        np.testing.assert_allclose(reference_fk(ik.joints.q[t])[:3, 3], r.tcp_poses[t, :3, 3], atol=1e-3)
    summary = demo.summary()
    assert summary["frames"] == 282 and summary["unreachable_frames"] == []


def test_gripper_symmetry_is_a_half_turn_about_approach() -> None:
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, 3] = [0.1, 0.2, 0.3]
    turned = flip_about_approach(poses)
    np.testing.assert_allclose(turned[:, :3, :3], np.diag([-1.0, -1.0, 1.0])[None].repeat(2, 0))
    np.testing.assert_allclose(turned[:, :3, 3], poses[:, :3, 3])
    np.testing.assert_allclose(flip_about_approach(turned), poses)


def test_exact_rotation_keeps_the_formula(real_demo_path) -> None:
    hand, _ = load_release_npy(real_demo_path)
    exact = retarget_to_robot(hand, use_gripper_symmetry=False)
    assert not exact.gripper_flipped
    from demodiffusion_core.retarget.gripper import retarget

    np.testing.assert_allclose(exact.retargeted.tcp_poses, retarget(hand)[0].tcp_poses)


def test_panda_model_is_reduced_to_the_arm() -> None:
    assert PandaModel().model.nq == 7
