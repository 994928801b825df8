"""The synthetic person (issue 12 item 3): each paper task's hand strategy puts the hand
where it says, on the object MuJoCo simulates, follows the object through the task's
motion, retargets to a gripper path that is not the expert's, and its capture model
matches the statistics measured on the authors' real release demo.

Independent references: the compiled MuJoCo geoms (signed distances computed here from
geom type, size and pose), the real release keypoints, rigid-transform fits."""
from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.retarget.gripper import retarget
from demodiffusion_core.sim.hand_model import HandShape, canonical_hand, palm_frame_keypoints
from demodiffusion_core.sim.human import (
    RELEASE_CALIBRATION_ERROR_M,
    HumanDemoParams,
    retarget_tool_offset,
    synthesize_demo,
)
from demodiffusion_core.sim.human_noise import tracking_statistics
from demodiffusion_core.sim.human_report import compare_to_expert, nearest_distances
from demodiffusion_core.sim.human_strategies import PINCH, STRATEGIES, hand_point, pinch_closure, strategy_for
from demodiffusion_core.sim.task import TaskEnv
from demodiffusion_core.sim.tasks import make_task
from demodiffusion_core.types import PANDA_TOOL_OFFSET, RetargetParams
from tests.sim.toy_task import PickBox

TASKS = ("close_laptop", "close_microwave", "drag_basket", "wipe_table", "iron_right", "pick_bear",
         "bowl_on_stove", "banana_on_plate")
CLEAN = HumanDemoParams(shape=HandShape()).clean()


@pytest.fixture(scope="module")
def demos():
    return {name: synthesize_demo(make_task(name), CLEAN, np.random.default_rng(0)) for name in TASKS}


def signed_distance(model: mujoco.MjModel, data: mujoco.MjData, geom: str, point: np.ndarray) -> float:
    """Signed distance (m) of a world point to a box, capsule, cylinder or sphere geom."""
    g = model.geom(geom).id
    local = data.geom_xmat[g].reshape(3, 3).T @ (np.asarray(point) - data.geom_xpos[g])
    size, kind = model.geom_size[g], model.geom_type[g]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        q = np.abs(local) - size
        return float(np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0))
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        axis = np.array([0.0, 0.0, np.clip(local[2], -size[1], size[1])])
        return float(np.linalg.norm(local - axis) - size[0])
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        q = np.array([np.hypot(local[0], local[1]) - size[0], abs(local[2]) - size[1]])
        return float(np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0))
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return float(np.linalg.norm(local) - size[0])
    raise AssertionError(f"geom type {kind} not handled")


def scene(name: str, demo):
    env = TaskEnv(make_task(name), demo.layout)
    env.reset()
    return env


def points_of(demo) -> np.ndarray:
    """(T, 3) the strategy's hand point in every clean frame."""
    return np.stack([hand_point(demo.hand_point, kp) for kp in demo.clean_keypoints])


# ---------------------------------------------------------- where the hand goes


def test_every_paper_task_has_a_person_strategy():
    assert set(STRATEGIES) == set(TASKS)
    assert strategy_for("pick_box") is None
    # A task without a strategy falls back to the robot-plan human.
    assert synthesize_demo(PickBox(), CLEAN, np.random.default_rng(0)).strategy == "robot_plan"
    with pytest.raises(ValidationError, match="strategy"):
        HumanDemoParams(strategy="robot")


@pytest.mark.parametrize("name", TASKS)
def test_the_hand_point_is_on_the_contact_the_strategy_names(demos, name):
    demo = demos[name]
    assert demo.strategy == name and len(demo.contact_frames) >= 2
    for frame, point in zip(demo.contact_frames, demo.contact_points):
        np.testing.assert_allclose(hand_point(demo.hand_point, demo.clean_keypoints[frame]), point, atol=5e-4)


#: First contact, in the scene as MuJoCo compiled it: (geom names, the test on the
#: signed distance (m) of the hand point): on the surface for pads / palm / hook,
#: inside the object for a pinch or a whole-hand grasp (the object between the pads).
FIRST_CONTACT = {
    "close_laptop": (("laptop_lid_geom",), "surface"),
    "close_microwave": (("microwave_door_geom",), "surface"),
    "drag_basket": (("basket_wall_right",), "surface"),
    "wipe_table": (("tissue_geom",), "surface"),
    "iron_right": (("iron_handle",), "inside"),
    "pick_bear": (("bear_neck",), "surface"),
    "bowl_on_stove": (tuple(f"bowl_wall_{i}" for i in range(12)), "inside"),
    "banana_on_plate": (("banana_middle",), "inside"),
}


def assert_first_contact(task, demo, geoms: tuple[str, ...], kind: str) -> None:
    """The demo's first contact, in the scene MuJoCo compiles for `task`, is on the
    surface of one of `geoms` (kind "surface", within 2 mm) or inside one ("inside")."""
    env = TaskEnv(task, demo.layout)
    env.reset()
    try:
        names = {env.model.geom(i).name for i in range(env.model.ngeom)}
        present = [g for g in geoms if g in names]
        assert present, f"{task.name}: none of {geoms} in the compiled scene"
        point = hand_point(demo.hand_point, demo.clean_keypoints[demo.contact_frames[0]])
        d = min(signed_distance(env.model, env.data, g, point) for g in present)
    finally:
        env.close()
    if kind == "surface":
        assert abs(d) < 0.002, f"{task.name}: hand point {d * 1000:.1f} mm from the surface"
    else:
        assert d < 0.0, f"{task.name}: hand point {d * 1000:.1f} mm outside the object"


@pytest.mark.parametrize("name", TASKS)
def test_first_contact_touches_the_simulated_object(demos, name):
    assert_first_contact(make_task(name), demos[name], *FIRST_CONTACT[name])


@pytest.mark.parametrize("name, hinge, geom, end_deg", [
    ("close_laptop", "laptop_hinge", "laptop_lid_geom", 10.0),
    ("close_microwave", "microwave_hinge", "microwave_door_geom", 3.0),
])
def test_the_hand_pushes_the_hinged_part_through_its_whole_closing(demos, name, hinge, geom, end_deg):
    """At every angle from the start down to the success angle, some frame has the hand
    point on the lid/door surface as MuJoCo poses it at that angle."""
    demo = demos[name]
    points = points_of(demo)
    env = scene(name, demo)
    try:
        adr = env.model.joint(hinge).qposadr[0]
        start = float(env.data.qpos[adr])
        data = mujoco.MjData(env.model)
        for angle in np.linspace(start, np.radians(end_deg), 12):
            data.qpos[:] = env.data.qpos
            data.qpos[adr] = angle
            mujoco.mj_kinematics(env.model, data)
            gap = min(abs(signed_distance(env.model, data, geom, p)) for p in points)
            assert gap < 0.003, f"{name}: at {np.degrees(angle):.0f} deg the hand is {gap * 1000:.1f} mm away"
    finally:
        env.close()


def test_carried_and_pushed_objects_end_where_the_task_counts_success(demos):
    """The object moves rigidly with the contact; where it ends is checked against the
    task's success geometry from MuJoCo."""
    moved = {n: demos[n].contact_points[-1] - demos[n].contact_points[0] for n in TASKS}
    basket, tissue = make_task("drag_basket"), make_task("wipe_table")
    assert moved["drag_basket"] @ np.asarray(basket.drag_direction) >= basket.success_distance
    assert np.linalg.norm(moved["wipe_table"][:2]) >= tissue.success_distance
    assert moved["pick_bear"][2] >= make_task("pick_bear").success_height
    for name, body, target in (("iron_right", "iron", "curtain_geom"), ("bowl_on_stove", "bowl", "stove_geom"),
                               ("banana_on_plate", "banana", "plate_geom")):
        env = scene(name, demos[name])
        try:
            end = env.body_pose(body)[:3, 3] + moved[name]
            g = env.model.geom(target).id
            local = env.data.geom_xmat[g].reshape(3, 3).T @ (end - env.data.geom_xpos[g])
            size = env.model.geom_size[g]
            if env.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
                assert np.hypot(local[0], local[1]) < size[0], name
            else:
                assert np.all(np.abs(local[:2]) < size[:2]), name
            if name != "iron_right":  # set down on the target's top, not dropped from a height
                assert 0.0 <= local[2] - size[2] <= 0.015, f"{name}: {local[2] - size[2]:.3f} m above the top"
        finally:
            env.close()


@pytest.mark.parametrize("name", TASKS)
def test_the_hand_stays_above_the_table(demos, name):
    # Keypoints are bone centres: 7 mm of soft tissue lie below a finger lying on the table.
    assert np.asarray(demos[name].clean_keypoints)[:, :, 2].min() > 0.006


# ------------------------------------------------------ what retargeting then does


@pytest.mark.slow
def test_retargeted_person_path_differs_from_the_expert_and_the_robot_plan_does_not():
    """The robot-plan human retargeted with its own grasp point follows the expert's
    path (up to the re-timing); the person retargeted with the one Panda offset does not.
    Measured figures per task: docs/human-model.md."""
    for name in ("close_laptop", "pick_bear", "banana_on_plate"):
        task = make_task(name)
        person = compare_to_expert(task, CLEAN)
        robot = compare_to_expert(task, replace(CLEAN, strategy="robot_plan"), tool_offset=tuple(CLEAN.grasp_point()))
        # The expert's path, recovered to round-off (0.06-0.2 mm measured) ...
        assert robot["deviation_mm"]["max"] < 1.0 and robot["expert_to_human_max_mm"] < 1.0, (name, robot)
        # ... and a person's, which goes 4-10 cm off it somewhere (measured 42-99 mm).
        assert person["deviation_mm"]["max"] > 20.0 and person["expert_to_human_max_mm"] > 20.0, (name, person)
        assert person["strategy"] == name and robot["strategy"] == "robot_plan"


def test_nearest_distances_to_a_polyline():
    path = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0]])
    pts = np.array([[0.5, 0.2, 0], [1.3, 0.5, 0], [-1.0, 0, 0], [1.0, 2.0, 0.0]])
    np.testing.assert_allclose(nearest_distances(pts, path), [0.2, 0.3, 1.0, 1.0])


def test_one_tool_offset_derived_from_the_typical_hand():
    """PANDA_TOOL_OFFSET is where the typical hand's pinch point (B + C) / 2 lies at a
    3-6.4 cm aperture, along the approach axis; every human gets it."""
    for aperture in (0.03, 0.04, 0.064):
        kp = canonical_hand(aperture, HandShape())  # retargeting frame: z approach
        mid = 0.5 * (kp[4] + kp[[8, 12, 16, 20]].mean(axis=0))
        assert abs(mid[2] - PANDA_TOOL_OFFSET[2]) < 0.01
        np.testing.assert_allclose(mid[:2], 0.0, atol=1e-4)
    np.testing.assert_allclose(retarget_tool_offset(HumanDemoParams(wrist_back=0.2)), PANDA_TOOL_OFFSET)


# ---------------------------------------------------------------- determinism


def test_the_person_demo_is_deterministic_from_its_seed():
    task = make_task("wipe_table")
    a = synthesize_demo(task, HumanDemoParams(), np.random.default_rng(7))
    b = synthesize_demo(task, HumanDemoParams(), np.random.default_rng(7))
    c = synthesize_demo(task, HumanDemoParams(), np.random.default_rng(8))
    np.testing.assert_array_equal(a.hand.valid, b.hand.valid)
    np.testing.assert_array_equal(np.nan_to_num(a.hand.keypoints), np.nan_to_num(b.hand.keypoints))
    np.testing.assert_array_equal(a.contact_points, b.contact_points)
    assert not np.array_equal(np.nan_to_num(a.hand.keypoints), np.nan_to_num(c.hand.keypoints))
    info = a.to_dict()
    assert info["strategy"] == "wipe_table" and info["hand_point"] == "palm" and len(info["contacts"]) >= 2


# --------------------------------------------- the capture model and the real demo


@pytest.fixture(scope="module")
def real_statistics(real_demo_path):
    return tracking_statistics(np.load(real_demo_path), 15.0)


def test_release_demo_statistics_are_the_documented_ones(real_statistics):
    s = real_statistics
    assert s.frames == 282 and s.clean_frames == 190 and s.bursts == 1
    assert s.bone_std_median_mm == pytest.approx(1.80, abs=0.01)
    assert s.jitter_mm == pytest.approx(1.73, abs=0.01)
    assert s.burst_seconds == pytest.approx(6.47, abs=0.01)
    assert s.off_fraction_in_bursts == pytest.approx(0.25, abs=0.01)
    assert s.off_persistence == pytest.approx(0.51, abs=0.01)
    assert s.off_error_median_mm == pytest.approx(43.6, abs=0.1)
    assert s.off_error_p90_mm == pytest.approx(65.6, abs=0.1)


def test_default_capture_noise_matches_the_release_demo(real_statistics):
    """Outside glitches: bone-length jitter and frame-to-frame jitter within 20 % of the
    real demo's, averaged over seeds and tasks; inside glitch bursts (forced to
    happen): the fraction of keypoints off, their persistence and error sizes."""
    quiet = replace(HumanDemoParams(), glitch_rate_hz=0.0, dropout_prob=0.0, frame_dropout_prob=0.0)
    stats = [tracking_statistics(synthesize_demo(make_task(n), quiet, np.random.default_rng(s)).hand.keypoints, 15.0)
             for n in ("close_laptop", "wipe_table") for s in range(2)]
    bone = np.mean([s.bone_std_median_mm for s in stats])
    jitter = np.mean([s.jitter_mm for s in stats])
    assert bone == pytest.approx(real_statistics.bone_std_median_mm, rel=0.2)
    assert jitter == pytest.approx(real_statistics.jitter_mm, rel=0.2)

    bursty = replace(quiet, glitch_rate_hz=HumanDemoParams().glitch_rate_hz, glitch_duration_s=(30.0, 30.0))
    g = tracking_statistics(synthesize_demo(make_task("close_laptop"), replace(bursty, glitch_rate_hz=1.0),
                                            np.random.default_rng(1)).hand.keypoints, 15.0)
    assert g.glitch_frame_fraction > 0.8
    assert g.off_fraction_in_bursts == pytest.approx(real_statistics.off_fraction_in_bursts, abs=0.08)
    assert g.off_persistence == pytest.approx(real_statistics.off_persistence, abs=0.1)
    assert g.off_error_median_mm == pytest.approx(real_statistics.off_error_median_mm, rel=0.15)
    assert g.off_error_p90_mm == pytest.approx(real_statistics.off_error_p90_mm, rel=0.15)


def test_tracking_statistics_recover_known_noise_and_a_known_glitch():
    rng = np.random.default_rng(0)
    T, sigma = 300, 0.002
    base = np.asarray(synthesize_demo(PickBox(), CLEAN, np.random.default_rng(0)).clean_keypoints)[:T]
    kp = base + rng.normal(0.0, sigma, base.shape)
    s = tracking_statistics(kp, 15.0)
    # A bone between two independently noisy points varies by about sqrt(2) sigma.
    assert s.bone_std_median_mm == pytest.approx(np.sqrt(2) * sigma * 1000, rel=0.15)
    assert s.glitch_frame_fraction == 0.0 and s.bursts == 0
    kp[50:55, 8] += [0.05, 0.0, 0.0]  # shorter than half the 1 s window: an outlier for the running median
    g = tracking_statistics(kp, 15.0)
    assert g.bursts == 1 and g.burst_seconds == pytest.approx(5 / 15.0)
    # One keypoint of 21 off, staying off through the burst (its 4 in-burst transitions).
    assert g.off_fraction_in_bursts == pytest.approx(1 / 21) and g.off_persistence == 1.0
    assert g.off_error_median_mm == pytest.approx(50.0, abs=5.0)
    with pytest.raises(ValidationError, match="keypoints"):
        tracking_statistics(kp[:, :20], 15.0)


def test_calibration_error_is_off_by_default_and_rigid_when_on():
    task = make_task("wipe_table")
    assert HumanDemoParams().calibration_error_m == 0.0 and HumanDemoParams().calibration_error_rad == 0.0
    exact = synthesize_demo(task, CLEAN, np.random.default_rng(3))
    np.testing.assert_array_equal(exact.hand.keypoints, exact.clean_keypoints)
    params = replace(CLEAN, calibration_error_m=RELEASE_CALIBRATION_ERROR_M, calibration_error_rad=0.02)
    off = synthesize_demo(task, params, np.random.default_rng(3))
    np.testing.assert_array_equal(off.clean_keypoints, exact.clean_keypoints)  # the same hand, seen wrong
    seen = off.hand.keypoints.reshape(-1, 3)
    true = np.asarray(off.clean_keypoints).reshape(-1, 3)
    # Kabsch fit: one rigid transform explains the whole demo to round-off.
    mu_s, mu_t = seen.mean(axis=0), true.mean(axis=0)
    U, _, Vt = np.linalg.svd((true - mu_t).T @ (seen - mu_s))
    R = (U @ Vt).T
    if np.linalg.det(R) < 0:
        raise AssertionError("reflection")
    residual = seen - ((true - mu_t) @ R.T + mu_s)
    assert np.abs(residual).max() < 1e-9
    assert 0.001 < np.linalg.norm(seen - true, axis=1).mean() < 0.1


# --------------------------------------------------------------------- the hand


def test_the_hand_is_a_right_hand_like_the_release_demo(real_demo_path):
    """Fingers curl to the side of forward x radial that the real right hand curls to."""

    def curl_side(kp):
        fwd = kp[9] - kp[0]
        radial = kp[5] - kp[17]
        n = np.cross(fwd, radial)
        return np.sign(n @ (kp[[8, 12, 16, 20]].mean(axis=0) - kp[[5, 9, 13, 17]].mean(axis=0)))

    real = np.load(real_demo_path)
    real_side = {curl_side(real[t]) for t in range(0, len(real), 10)}
    assert len(real_side) == 1
    for c in (0.2, 0.5, 0.8):
        assert curl_side(palm_frame_keypoints(c, HandShape())) in real_side
    demo = synthesize_demo(make_task("pick_bear"), CLEAN, np.random.default_rng(0))
    assert curl_side(demo.clean_keypoints[demo.contact_frames[-1]]) in real_side


def test_retargeting_the_person_uses_its_keypoints_only(demos):
    """tcp_poses is what retargeting the clean keypoints with the Panda offset gives."""
    demo = demos["drag_basket"]
    out, _ = retarget(demo.hand, RetargetParams(smoothing="none", outlier_threshold=0.0, tool_offset=PANDA_TOOL_OFFSET))
    np.testing.assert_allclose(out.tcp_poses[:, :3, 3], demo.tcp_poses[:, :3, 3], atol=1e-9)


def test_the_banana_grasp_closes_the_gripper_the_way_the_papers_people_did(demos):
    """The paper's all-fingers rule closed the gripper on its people's banana grasps
    (Table I: kinematic retargeting 70 %). A thumb-index tip pinch of this hand at the
    banana's width cannot close it (|B - C| above 80 % of the 8 cm opening); the
    prismatic grasp closes it from the first contact to the release and not before."""
    task = make_task("banana_on_plate")
    width = 2 * task.banana.radius
    shape = HandShape()
    pinch = palm_frame_keypoints(pinch_closure(shape, PINCH, width), shape, PINCH)
    assert np.linalg.norm(pinch[4] - pinch[[8, 12, 16, 20]].mean(axis=0)) > 0.8 * 0.08
    demo = demos["banana_on_plate"]
    assert demo.hand_point == "thumb_fingers"
    out, _ = retarget(demo.hand, RetargetParams(smoothing="none", outlier_threshold=0.0, tool_offset=PANDA_TOOL_OFFSET))
    # Contacts: reached pre-shaped, closed, lifted, carried, set down, opened.
    reached, closed, set_down, opened = (int(demo.contact_frames[i]) for i in (0, 1, -2, -1))
    assert out.closed[closed:set_down + 1].all()
    assert not out.closed[:reached + 1].any()
    assert not out.closed[opened:].any()
    grasp = reached
    # The palm faces the table and the wrist stays on the person's side (-x) of the grasp.
    kp = demo.clean_keypoints[grasp]
    palmar = np.cross(kp[9] - kp[0], kp[17] - kp[5])
    assert palmar[2] / np.linalg.norm(palmar) < -0.7
    assert kp[0, 0] < hand_point("thumb_fingers", kp)[0]


def test_a_pinch_degenerate_for_retargeting_still_gives_a_demo():
    """In this wide scene the bowl pinch lines the thumb tip up with the mean finger tip
    (seen from the wrist) in some frames: retargeting reports them, the demo is made."""
    task = make_task("bowl_on_stove")
    layout = task.sample_layout(np.random.default_rng(2), spread=2.0, distractors=1)
    demo = synthesize_demo(task, HumanDemoParams(), np.random.default_rng(2), layout=layout)
    _, report = retarget(demo.hand, RetargetParams(tool_offset=PANDA_TOOL_OFFSET))
    assert len(report.collinear_frames) > 0
    R = np.asarray(demo.wrist_poses)[:, :3, :3]
    np.testing.assert_allclose(np.einsum("tji,tjk->tik", R, R), np.tile(np.eye(3), (len(R), 1, 1)), atol=1e-9)


def test_the_whole_hand_grasp_closes_until_the_fingers_touch_the_neck(demos):
    """Closure from the object: tighter for a thinner neck; once closed, no keypoint (a
    bone centre) is inside the simulated neck and some finger's skin is on it."""
    from demodiffusion_core.sim.human_strategies import PAD_DEPTH_M, POWER, power_closure

    closures = [power_closure(HandShape(), POWER, r) for r in (0.03, 0.02, 0.015)]
    assert 0.0 < closures[0] < closures[1] < closures[2] <= 1.0
    demo = demos["pick_bear"]
    env = scene("pick_bear", demo)
    try:
        kp = demo.clean_keypoints[demo.contact_frames[1]]  # the hand closed on the neck
        d = np.array([signed_distance(env.model, env.data, "bear_neck", p) for p in kp])
    finally:
        env.close()
    assert d.min() > -1e-3
    finger_joints = [6, 7, 8, 10, 11, 12, 14, 15, 16]
    assert d[finger_joints].min() < PAD_DEPTH_M + 0.003
