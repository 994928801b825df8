"""Synthetic human demonstrations: the kinematic hand, re-timing, grasp geometry and
capture model of `demodiffusion_core.sim.human`, checked against the retargeting of
DESIGN.md section 2 and against the authors' real release demo."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.retarget.gripper import retarget
from demodiffusion_core.sim.expert import densify
from demodiffusion_core.sim.human import (
    CHAINS,
    FingerFlexion,
    HandShape,
    HumanDemoParams,
    aperture_range,
    hand_keypoints,
    human_timing,
    retarget_tool_offset,
    sample_hand_shape,
    synthesize_demo,
)
from demodiffusion_core.types import PANDA_TOOL_OFFSET, HandTrajectory, RetargetParams
from tests.sim.toy_task import PickBox


RATE = 15.0
CLEAN = HumanDemoParams(shape=HandShape()).clean()


def exact_retarget(hand, params):
    """Retarget with the robot-plan human's own grasp point as the tool offset (what
    recovers its plan exactly; no user knows it: the product uses PANDA_TOOL_OFFSET)."""
    return retarget(hand, RetargetParams(smoothing="none", outlier_threshold=0.0,
                                         tool_offset=tuple(params.grasp_point())))


def rotation_deg(Ra, Rb):
    rel = np.einsum("...ji,...jk->...ik", Ra, Rb)
    return np.degrees(np.linalg.norm(Rotation.from_matrix(rel).as_rotvec(), axis=-1))


def bone_lengths(kp):
    """(..., 5, 4) lengths of the 20 bones of (..., 21, 3) keypoints."""
    chains = np.asarray(CHAINS)
    return np.linalg.norm(kp[..., chains[:, 1:], :] - kp[..., chains[:, :-1], :], axis=-1)


def random_pose(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return T


@pytest.fixture(scope="module")
def clean_demo():
    return synthesize_demo(PickBox(), CLEAN, np.random.default_rng(0))


@pytest.fixture(scope="module")
def real_keypoints(real_demo_path):
    return np.load(real_demo_path)


# ------------------------------------------------------------------ the hand itself


def test_hand_keypoints_retarget_to_the_wrist_pose_and_aperture():
    rng = np.random.default_rng(3)
    shape = sample_hand_shape(rng)
    for aperture in (0.03, 0.04, 0.065, 0.09, 0.10):
        pose = random_pose(rng)
        kp = hand_keypoints(pose, aperture, shape)
        assert kp.shape == (21, 3)
        B, C = kp[4], kp[[8, 12, 16, 20]].mean(axis=0)
        assert np.linalg.norm(B - C) == pytest.approx(aperture, abs=1e-9)
        hand = HandTrajectory.from_keypoints(kp[None], RATE)
        out, _ = retarget(hand, RetargetParams(smoothing="none", outlier_threshold=0.0, max_width=0.2))
        np.testing.assert_allclose(out.tcp_poses[0], pose, atol=1e-9)
        assert out.opening[0] * 0.2 == pytest.approx(aperture, abs=1e-9)
        np.testing.assert_allclose(bone_lengths(kp), shape.bone_lengths(), atol=1e-12)


def test_hand_is_anatomical_thumb_opposes_fingers():
    kp = hand_keypoints(np.eye(4), 0.04, HandShape())
    # y of the retargeting frame points from the finger tips to the thumb tip; z ahead.
    assert kp[4, 1] > 0 and np.all(kp[[8, 12, 16, 20], 1] < kp[4, 1])
    assert np.all(kp[[4, 8, 12, 16, 20], 2] > 0.05)
    # Fingers flex more when closed: the tips come nearer to the wrist.
    open_kp = hand_keypoints(np.eye(4), 0.10, HandShape())
    assert np.all(np.linalg.norm(kp[[8, 12, 16, 20]], axis=1) < np.linalg.norm(open_kp[[8, 12, 16, 20]], axis=1))


def test_hand_keypoints_rejects_impossible_aperture_and_bad_pose():
    lo, hi = aperture_range(HandShape())
    with pytest.raises(ValidationError, match="aperture_m"):
        hand_keypoints(np.eye(4), hi + 0.01)
    with pytest.raises(ValidationError, match="aperture_m"):
        hand_keypoints(np.eye(4), lo - 0.001)
    with pytest.raises(ValidationError, match="wrist_pose"):
        hand_keypoints(np.full((4, 4), np.nan), 0.05)
    with pytest.raises(ValidationError, match="rotation"):
        hand_keypoints(np.diag([1.0, 1.0, -1.0, 1.0]), 0.05)


def test_every_sampled_hand_spans_open_and_grasp_apertures():
    rng = np.random.default_rng(7)
    p = HumanDemoParams()
    for _ in range(40):
        shape = sample_hand_shape(rng)
        lo, hi = aperture_range(shape, p.flexion)
        assert lo < 0.03 and hi > p.open_aperture_m * shape.scale


def test_shape_and_params_validation():
    with pytest.raises(ValidationError, match="bones"):
        HandShape(bones=((0.01,) * 4,) * 4)
    with pytest.raises(ValidationError, match="scale"):
        HandShape(scale=3.0)
    with pytest.raises(ValidationError, match="dropout_prob"):
        HumanDemoParams(dropout_prob=1.0)
    with pytest.raises(ValidationError, match="grasp_aperture_m"):
        HumanDemoParams(grasp_aperture_m=0.2)
    with pytest.raises(ValidationError, match="warp_amplitude"):
        HumanDemoParams(warp_amplitude=1.5)
    with pytest.raises(ValidationError, match="noise_sigma_m"):
        HumanDemoParams(noise_sigma_m=float("nan"))
    with pytest.raises(ValidationError, match="finger_yaw"):
        FingerFlexion(finger_yaw=(0.0,))


# ------------------------------------------------------------ demo vs. the plan


def test_clean_demo_retargets_to_the_densified_plan(clean_demo):
    demo = clean_demo
    out, report = exact_retarget(demo.hand, CLEAN)
    ref, grip = densify(demo.start_pose, 0.0, list(demo.keyframes), RATE)
    ref = np.concatenate([demo.start_pose[None], ref])
    grip = np.concatenate([[0.0], grip])
    assert out.num_frames == len(ref) == demo.num_frames
    assert not report.degenerate_frames
    pos_err = np.linalg.norm(out.tcp_poses[:, :3, 3] - ref[:, :3, 3], axis=-1)
    assert pos_err.max() < 2e-3
    assert rotation_deg(out.tcp_poses[:, :3, :3], ref[:, :3, :3]).max() < 1.0
    np.testing.assert_allclose(demo.tcp_poses, ref, atol=1e-9)
    np.testing.assert_array_equal(demo.gripper, grip)
    # Closed flags match the plan except while the fingers are moving (finger_motion_s
    # after each gripper command).
    planned = grip > 0.5
    mismatch = np.flatnonzero(out.closed != planned)
    changes = np.flatnonzero(np.diff(planned.astype(int))) + 1
    lag = int(np.ceil(CLEAN.finger_motion_s * RATE))
    assert all(any(0 <= m - c < lag for c in changes) for m in mismatch)
    assert planned.sum() > 20 and (~planned).sum() > 20


def test_instant_fingers_give_exactly_the_plans_gripper():
    params = HumanDemoParams(shape=HandShape(), finger_motion_s=0.0).clean()
    demo = synthesize_demo(PickBox(), params, np.random.default_rng(0))
    out, _ = exact_retarget(demo.hand, params)
    np.testing.assert_array_equal(out.closed, demo.gripper > 0.5)
    assert np.all(out.opening[demo.gripper < 0.5] == 1.0)  # open hand is wider than the Panda
    np.testing.assert_allclose(out.opening[demo.gripper > 0.5], params.grasp_aperture_m / 0.08, atol=1e-9)


def test_grasp_geometry_wrist_behind_grasp_point_and_rotation_offset():
    rot = (0.05, -0.08, 0.1)
    params = HumanDemoParams(shape=HandShape(), lateral_offset=(0.01, -0.02), rotation_offset=rot).clean()
    demo = synthesize_demo(PickBox(), params, np.random.default_rng(0))
    # Without the tool offset (the paper's choice) the TCP lands on the wrist, behind.
    raw, _ = retarget(demo.hand, RetargetParams(smoothing="none", outlier_threshold=0.0))
    gap = np.linalg.norm(raw.tcp_poses[:, :3, 3] - demo.tcp_poses[:, :3, 3], axis=-1)
    np.testing.assert_allclose(gap, np.linalg.norm(params.grasp_point()), atol=1e-9)
    # With it the position is exact and the rotation differs by the fixed offset.
    out, _ = exact_retarget(demo.hand, params)
    np.testing.assert_allclose(out.tcp_poses[:, :3, 3], demo.tcp_poses[:, :3, 3], atol=1e-9)
    R_off = Rotation.from_rotvec(rot).as_matrix()
    np.testing.assert_allclose(out.tcp_poses[:, :3, :3], demo.tcp_poses[:, :3, :3] @ R_off, atol=1e-9)
    assert rotation_deg(out.tcp_poses[:, :3, :3], demo.tcp_poses[:, :3, :3]).min() > 5.0
    # Retargeting's tool offset is the one Panda constant, whatever this human's grasp point.
    np.testing.assert_allclose(retarget_tool_offset(params), PANDA_TOOL_OFFSET)
    np.testing.assert_allclose(retarget_tool_offset(), PANDA_TOOL_OFFSET)


def test_human_pace_is_slower_than_the_robot_and_within_peak_speed(clean_demo):
    plan_s = 2.0 + 1.5 + 0.7 + 1.5
    demo = clean_demo
    moving = demo.keyframes[1:-1]
    assert all(h.duration >= r - 1e-9 for h, r in zip(moving, (2.0, 1.5, 0.7, 1.5)))
    assert demo.duration_s > plan_s + CLEAN.start_hold_s + CLEAN.end_hold_s
    speed = np.linalg.norm(np.diff(demo.tcp_poses[:, :3, 3], axis=0), axis=-1) * RATE
    assert speed.max() <= CLEAN.peak_speed_m_s * 1.02
    assert speed.max() > 0.8 * CLEAN.peak_speed_m_s
    faster = human_timing(demo.start_pose, list(demo.keyframes[1:-1]), HumanDemoParams(speed=2.0))
    assert sum(k.duration for k in faster) < sum(k.duration for k in demo.keyframes)


def test_time_warp_is_smooth_monotone_and_keeps_the_ends():
    params = replace(CLEAN, warp_amplitude=0.3)
    demo = synthesize_demo(PickBox(), params, np.random.default_rng(5))
    tau, t = demo.warped_time, demo.hand.timestamps
    assert np.all(np.diff(tau) > 0)
    assert tau[0] == 0.0 and tau[-1] == pytest.approx(t[-1])
    assert np.abs(tau - t).max() > 0.05
    rate = np.diff(tau) / np.diff(t)
    assert rate.min() > 0.69 and rate.max() < 1.31
    out, _ = exact_retarget(demo.hand, params)  # still exactly the plan at the warped times
    np.testing.assert_allclose(out.tcp_poses[:, :3, 3], demo.tcp_poses[:, :3, 3], atol=1e-9)


# ------------------------------------------------------------------- capture model


def test_bone_lengths_equal_the_shape():
    shape = sample_hand_shape(np.random.default_rng(11))
    params = HumanDemoParams(shape=shape).clean()
    demo = synthesize_demo(PickBox(), params, np.random.default_rng(1))
    lengths = bone_lengths(demo.hand.keypoints)
    np.testing.assert_allclose(lengths, np.broadcast_to(shape.bone_lengths(), lengths.shape), atol=1e-12)
    assert demo.shape == shape


def test_noise_sigma_is_respected():
    sigma = 0.004
    params = replace(CLEAN, noise_sigma_m=sigma, noise_correlation_s=0.0)
    demo = synthesize_demo(PickBox(), params, np.random.default_rng(2))
    residual = demo.hand.keypoints - demo.clean_keypoints
    n = residual.size
    assert residual.std() == pytest.approx(sigma, rel=5 / np.sqrt(2 * n))  # 5 standard errors
    assert abs(residual.mean()) < 4 * sigma / np.sqrt(n)
    np.testing.assert_allclose(residual.reshape(-1, 3).std(axis=0), sigma, rtol=0.05)


def test_correlated_noise_has_sigma_and_its_time_constant():
    sigma, tau = 0.003, 0.1
    params = replace(CLEAN, noise_sigma_m=sigma, noise_correlation_s=tau)
    demo = synthesize_demo(PickBox(), params, np.random.default_rng(6))
    e = (demo.hand.keypoints - demo.clean_keypoints).reshape(demo.num_frames, -1)
    phi = np.exp(-1.0 / (RATE * tau))
    n_eff = e.size * (1 - phi) / (1 + phi)
    assert e.std() == pytest.approx(sigma, rel=5 / np.sqrt(2 * n_eff))
    lag1 = (e[1:] * e[:-1]).mean() / (e**2).mean()
    assert lag1 == pytest.approx(phi, abs=0.05)


def test_glitches_add_bursts_of_large_errors():
    params = replace(CLEAN, glitch_rate_hz=0.3, glitch_sigma_m=0.02)
    demo = synthesize_demo(PickBox(), params, np.random.default_rng(4))
    err = np.linalg.norm(demo.hand.keypoints - demo.clean_keypoints, axis=-1).max(axis=1)
    bad = err > 0
    assert 0 < bad.sum() < len(bad)
    assert np.median(err[bad]) > 0.02


def test_dropouts_become_invalid_nan_keypoints():
    params = replace(CLEAN, dropout_prob=0.2, frame_dropout_prob=0.1)
    demo = synthesize_demo(PickBox(), params, np.random.default_rng(3))
    hand = demo.hand
    assert np.all(np.isnan(hand.keypoints[~hand.valid]))
    assert np.all(np.isfinite(hand.keypoints[hand.valid]))
    frames_lost = ~hand.valid.any(axis=1)
    assert frames_lost.sum() >= 3
    partial = hand.valid[~frames_lost]
    assert (~partial).mean() == pytest.approx(0.2, abs=0.04)
    np.testing.assert_array_equal(hand.confidence, hand.valid.astype(float))
    # The valid ones are the clean keypoints (no noise in these params).
    np.testing.assert_allclose(hand.keypoints[hand.valid], demo.clean_keypoints[hand.valid])


def test_deterministic_per_seed():
    params = HumanDemoParams()
    a = synthesize_demo(PickBox(), params, np.random.default_rng(42))
    b = synthesize_demo(PickBox(), params, np.random.default_rng(42))
    c = synthesize_demo(PickBox(), params, np.random.default_rng(43))
    np.testing.assert_array_equal(a.hand.keypoints, b.hand.keypoints)
    np.testing.assert_array_equal(a.hand.valid, b.hand.valid)
    assert a.shape == b.shape
    assert not np.array_equal(np.nan_to_num(a.hand.keypoints), np.nan_to_num(c.hand.keypoints))
    assert a.task_name == "pick_box" and a.layout == PickBox().nominal_layout()
    info = json.loads(json.dumps(a.to_dict()))
    assert info["task"] == "pick_box" and info["frames"] == a.num_frames
    assert info["shape"]["scale"] == a.shape.scale
    assert info["params"]["noise_sigma_m"] == params.noise_sigma_m


def test_default_demo_is_a_usable_capture():
    params = HumanDemoParams()
    demo = synthesize_demo(PickBox(), params, np.random.default_rng(0))
    out, report = retarget(demo.hand, RetargetParams(tool_offset=tuple(retarget_tool_offset(params))))
    err = np.linalg.norm(out.tcp_poses[:, :3, 3] - demo.tcp_poses[:, :3, 3], axis=-1)
    assert np.median(err) < 0.02
    assert (out.closed == (demo.gripper > 0.5)).mean() > 0.9
    assert demo.hand.rate_hz == 15.0 and demo.hand.handedness == "right"


def test_layout_argument_is_used():
    layout = PickBox().sample_layout(np.random.default_rng(1))
    demo = synthesize_demo(PickBox(), CLEAN, np.random.default_rng(0), layout=layout)
    box = np.array(layout.placement("box").pos)
    grasp = demo.tcp_poses[np.argmax(demo.gripper > 0.5), :3, 3]
    np.testing.assert_allclose(grasp[:2], box[:2], atol=0.01)


# ------------------------------------------------------------------ real-data check


def test_bone_lengths_and_open_aperture_within_the_real_demo(real_keypoints):
    real = real_keypoints
    real_bones = bone_lengths(real)                              # (T, 5, 4)
    lo, hi = real_bones.min(axis=0), real_bones.max(axis=0)
    width = np.linalg.norm(real[:, 4] - real[:, [8, 12, 16, 20]].mean(axis=1), axis=-1)
    rng = np.random.default_rng(0)
    shapes = [HandShape()] + [sample_hand_shape(rng) for _ in range(20)]
    p = HumanDemoParams()
    for shape in shapes:
        kp = hand_keypoints(np.eye(4), p.open_aperture_m * shape.scale, shape, p.flexion)
        bones = bone_lengths(kp)
        margin = 0.0 if shape.scale == 1.0 else 0.15   # sampled hands may be 15% off the one person
        assert np.all(bones >= lo * (1 - margin)) and np.all(bones <= hi * (1 + margin))
        assert width.min() * (1 - margin) <= p.open_aperture_m * shape.scale <= width.max() * (1 + margin)
    # The default hand's bones sit near the real hand's medians.
    np.testing.assert_allclose(HandShape().bone_lengths(), np.median(real_bones, axis=0), atol=0.005)
