"""Calibration against synthetic ground truth: board views rendered in virtual cameras
with known K, distortion and poses (`BoardViewRenderer`: exact homography warps, or a
per-pixel remap through the distortion model)."""
from __future__ import annotations

import json
import os
import re

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering, before mujoco is first imported

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest
from scipy.spatial.transform import Rotation

from demodiffusion_core.capture.bundle import Observations, bundle_adjust, project
from demodiffusion_core.capture.calibration import (
    CalibrationError,
    CalibrationOptions,
    calibrate_intrinsics,
    calibrate_rig,
)
from demodiffusion_core.capture.charuco import BoardViewRenderer, CharucoBoardSpec, render_board
from demodiffusion_core.capture.rig import Camera
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.capture_rig import rig_from_model
from demodiffusion_core.sim.scene import SceneConfig, build_scene

SIZE = (640, 480)
#: The issue's board (7x5, 40/30 mm, DICT_5X5_100) for single-camera intrinsics.
BOARD = CharucoBoardSpec((7, 5), 0.04, 0.03, "DICT_5X5_100")
#: A coarser board for the rig, legible from 0.7 m at 45-60 degrees of foreshortening.
RIG_BOARD = CharucoBoardSpec((6, 5), 0.05, 0.0375, "DICT_4X4_50")
#: A 50 x 40 cm board for the simulation's capture cameras, 1.25 m away.
SIM_BOARD = CharucoBoardSpec((5, 4), 0.10, 0.075, "DICT_4X4_50")
K_TRUE = np.array([[612.0, 0.0, 322.4], [0.0, 608.5, 236.9], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.21, 0.06, 0.0007, -0.0004, 0.0])


def board_pose_in_camera(spec: CharucoBoardSpec, centre_cam: np.ndarray, tilt: np.ndarray, spin_deg: float) -> np.ndarray:
    """T_cam_board with the board's centre at `centre_cam`, tilted by the rotation vector `tilt` (deg)
    and spun by `spin_deg` about its normal, facing the camera."""
    R = Rotation.from_rotvec(np.radians(tilt)).as_matrix() @ Rotation.from_euler("z", spin_deg, degrees=True).as_matrix()
    w, h = spec.size_m
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre_cam - R @ np.array([w / 2, h / 2, 0.0])
    return T


def intrinsics_poses(spec: CharucoBoardSpec, n: int, seed: int) -> list[np.ndarray]:
    """`n` varied board poses: distances 0.45-0.8 m, off-centre, tilted 15-45 deg about varied axes."""
    rng = np.random.default_rng(seed)
    poses = []
    for i in range(n):
        z = rng.uniform(0.45, 0.8)
        centre = np.array([rng.uniform(-0.18, 0.18) * z, rng.uniform(-0.13, 0.13) * z, z])
        axis_angle = rng.uniform(0, 2 * np.pi)
        tilt_deg = rng.uniform(15, 45) if i else 0.0
        tilt = tilt_deg * np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])
        poses.append(board_pose_in_camera(spec, centre, tilt, rng.uniform(-25, 25)))
    return poses


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_world_cam of an OpenCV camera (x right, y down, z forward) at `eye` looking at `target`."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


def rig_truth() -> list[Camera]:
    """Four cameras around a table spot at (0.5, 0, 0.05), 0.7 m away, 45-55 deg above it."""
    target = np.array([0.5, 0.0, 0.05])
    cams = []
    for i, (az, el, f) in enumerate([(30, 50, 600), (-40, 45, 620), (150, 55, 590), (-140, 48, 610)]):
        a, e = np.radians(az), np.radians(el)
        eye = target + 0.7 * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        K = np.array([[f, 0, 319.5 + 3 * i], [0, f * 1.002, 239.5 - 2 * i], [0, 0, 1]])
        dist = DIST_TRUE * [0.5, 0.5, 1, 1, 0] if i == 1 else np.zeros(5)
        cams.append(Camera(f"cam{i}", *SIZE, K, dist, look_at(eye, target)))
    return cams


def board_world_poses(spec: CharucoBoardSpec, n: int, seed: int, centre: tuple[float, float, float] = (0.5, 0.0, 0.05),
                      spread: float = 0.08) -> list[np.ndarray]:
    """Board poses around `centre`, +-spread in x and y, face up, tilted up to 25 deg and turned about z."""
    rng = np.random.default_rng(seed)
    w, h = spec.size_m
    face_up = np.diag([1.0, -1.0, -1.0])  # board z (into the board) points down
    poses = []
    for i in range(n):
        R = (Rotation.from_rotvec(np.radians(rng.uniform(-25, 25, 3) * [1, 1, 0])).as_matrix()
             @ Rotation.from_euler("z", rng.uniform(-40, 40), degrees=True).as_matrix() @ face_up)
        c = np.array(centre) + [rng.uniform(-spread, spread), rng.uniform(-spread, spread), rng.uniform(-0.04, 0.1)]
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = c - R @ np.array([w / 2, h / 2, 0.0])
        poses.append(T)
    return poses


def render_rig_views(cams: list[Camera], boards: list[np.ndarray], spec: CharucoBoardSpec, close_views: int = 0,
                     supersample: int = 3) -> tuple[dict[str, list[np.ndarray]], dict[str, list[np.ndarray]]]:
    """(shared views of the world board poses, per camera `close_views` close-up views for its intrinsics)."""
    views, close = {}, {}
    for i, cam in enumerate(cams):
        r = BoardViewRenderer(spec, cam.K, cam.dist, SIZE, supersample=supersample)
        views[cam.name] = [r.render(cam.T_cam_world @ T) for T in boards]
        close[cam.name] = [r.render(T) for T in intrinsics_poses(spec, close_views, seed=100 + i)]
    return views, close


def rotation_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(Ra.T @ Rb).magnitude()))


@pytest.fixture(scope="module")
def views_no_dist() -> list[np.ndarray]:
    r = BoardViewRenderer(BOARD, K_TRUE, None, SIZE)
    return [r.render(T) for T in intrinsics_poses(BOARD, 14, seed=3)]


def test_intrinsics_recover_focal_length_without_distortion(views_no_dist) -> None:
    seen = []
    res = calibrate_intrinsics(views_no_dist, BOARD, progress=lambda f, m: seen.append(f))
    fx, fy = res.K[0, 0], res.K[1, 1]
    assert abs(fx / K_TRUE[0, 0] - 1) < 0.005 and abs(fy / K_TRUE[1, 1] - 1) < 0.005
    assert np.allclose(res.K[:2, 2], K_TRUE[:2, 2], atol=2.0)
    assert res.rms_px < 0.5
    assert np.abs(res.dist[:4]).max() < 0.02
    assert seen[-1] == 1.0 and all(0 <= a <= b <= 1 for a, b in zip(seen, seen[1:]))
    # The report: every image is either used or rejected with a reason, and it is JSON-able.
    assert len(res.views_used) + len(res.rejected) == len(views_no_dist)
    assert len(res.view_errors) == len(res.views_used)
    assert all(e.rms_px < 0.5 and e.corners >= 8 for e in res.view_errors)
    d = json.loads(json.dumps(res.to_dict()))
    assert set(d) >= {"K", "dist", "rms_px", "views_used", "views_rejected", "per_view", "coverage", "warnings"}
    assert d["views_used"] == len(res.views_used) and d["rms_px"] == pytest.approx(res.rms_px)


def test_intrinsics_recover_distortion() -> None:
    r = BoardViewRenderer(BOARD, K_TRUE, DIST_TRUE, SIZE, supersample=3)
    images = [r.render(T) for T in intrinsics_poses(BOARD, 16, seed=5)]
    res = calibrate_intrinsics(images, BOARD, options=CalibrationOptions(fix_k3=True))
    assert abs(res.K[0, 0] / K_TRUE[0, 0] - 1) < 0.005 and abs(res.K[1, 1] / K_TRUE[1, 1] - 1) < 0.005
    assert res.rms_px < 0.5
    # The fitted model maps the image like the true one: compare where both put points on a grid.
    u, v = np.meshgrid(np.linspace(40, 600, 8), np.linspace(40, 440, 6))
    rays = np.stack([(u.ravel() - 320) / 610, (v.ravel() - 240) / 610, np.ones(u.size)], 1)
    true = Camera("t", *SIZE, K_TRUE, DIST_TRUE, np.eye(4)).project(rays)
    fit = Camera("f", *SIZE, res.K, res.dist, np.eye(4)).project(rays)
    assert np.abs(fit - true).max() < 1.0


def test_bad_views_are_rejected_with_reasons(views_no_dist) -> None:
    blank = np.full((480, 640), 128, np.uint8)
    cut = views_no_dist[1].copy()
    cut[:, 260:] = 128  # most of the board hidden: 4 corners left
    # A wavy warp displaces corners by up to 4 px, inconsistently with any pinhole view.
    y, x = np.mgrid[0:480, 0:640].astype(np.float32)
    wavy = cv2.remap(views_no_dist[2], x + 4 * np.sin(2 * np.pi * y / 90), y + 4 * np.sin(2 * np.pi * x / 110),
                     cv2.INTER_LINEAR)
    images = [views_no_dist[0], cut, blank, wavy, *views_no_dist[3:]]
    names = [f"img{i:02d}" for i in range(len(images))]
    res = calibrate_intrinsics(images, BOARD, names=names)
    reasons = {r.view: r.reason for r in res.rejected}
    assert reasons["img02"] == "no board found"
    assert re.fullmatch(r"only \d corners, need >= 8", reasons["img01"]), reasons
    assert re.fullmatch(r"reprojection error \d+\.\d\d px > 1 px", reasons["img03"]), reasons
    assert set(res.views_used) == set(names) - {"img01", "img02", "img03"}
    assert res.rms_px < 0.5


def test_no_board_names_the_images() -> None:
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (480, 640), dtype=np.uint8) for _ in range(3)]
    with pytest.raises(CalibrationError, match=r"no ChArUco 7x5 .* found in any of the 3 images \(a, b, c\)"):
        calibrate_intrinsics(images, BOARD, names=["a", "b", "c"])


def test_too_few_views(views_no_dist) -> None:
    with pytest.raises(CalibrationError, match=r"only 3 usable board views, need >= 4"):
        calibrate_intrinsics(views_no_dist[:3], BOARD)
    other = CharucoBoardSpec((7, 5), 0.04, 0.03, "DICT_6X6_100")
    with pytest.raises(CalibrationError, match="found in any"):
        calibrate_intrinsics(views_no_dist[:4], other)


def test_mixed_image_sizes_are_refused(views_no_dist) -> None:
    small = views_no_dist[1][:240, :320]
    with pytest.raises(CalibrationError, match=r"images differ in size .*320x240"):
        calibrate_intrinsics([views_no_dist[0], small, *views_no_dist[2:6]], BOARD)


def test_coverage_and_tilt_warnings() -> None:
    # Fronto-parallel views, all in the image centre: poor coverage, no tilt, few views.
    r = BoardViewRenderer(BOARD, K_TRUE, None, SIZE)
    poses = [board_pose_in_camera(BOARD, np.array([dx, 0.0, 0.9]), np.array([0.0, 0.0, 0.0]), spin)
             for dx, spin in [(-0.02, 0), (0.0, 5), (0.02, -5), (0.01, 10), (-0.01, -10)]]
    res = calibrate_intrinsics([r.render(T) for T in poses], BOARD)
    text = " ".join(res.warnings)
    assert "cells of a 4x4 image grid" in text and "row 1 col 1" in text
    assert "never tilted" in text and "only 5 views" in text
    assert res.coverage < 0.7


def _pose_errors(rig, truth: list[Camera]) -> tuple[float, float]:
    pos = max(np.linalg.norm(rig.camera(c.name).center - c.center) for c in truth)
    rot = max(rotation_deg(rig.camera(c.name).T_world_cam[:3, :3], c.T_world_cam[:3, :3]) for c in truth)
    return float(pos), float(rot)


@pytest.fixture(scope="module")
def rig_case():
    truth = rig_truth()
    boards = board_world_poses(RIG_BOARD, 12, seed=11)
    views, close = render_rig_views(truth, boards, RIG_BOARD, close_views=12)
    return truth, boards, views, close


def test_rig_with_true_intrinsics_recovers_poses(rig_case) -> None:
    truth, boards, views, _ = rig_case
    names = [f"t{j:03d}" for j in range(len(boards))]
    intr = {c.name: (c.K, c.dist) for c in truth}
    steps = []
    rig, report = calibrate_rig(views, RIG_BOARD, intr, boards[4], view_names=names, reference_view="t004",
                                progress=lambda f, m: steps.append((f, m)))
    pos, rot = _pose_errors(rig, truth)
    assert pos < 0.002 and rot < 0.2, (pos, rot)
    assert report.rms_px < 0.5 and report.rms_px <= report.initial_rms_px
    assert rig.world == "robot_base" and rig.names == ("cam0", "cam1", "cam2", "cam3")
    assert report.reference_view == "t004" and steps[-1][0] == 1.0
    # Projection through the calibrated rig agrees with the true one (OpenCV model) on the board corners.
    pts = (boards[0][:3, :3] @ RIG_BOARD.corner_points().T).T + boards[0][:3, 3]
    for cam in truth:
        assert np.abs(rig.camera(cam.name).project(pts) - cam.project(pts)).max() < 0.5
    d = json.loads(json.dumps(report.to_dict()))
    assert set(d["per_camera"]) == {"cam0", "cam1", "cam2", "cam3"}
    assert all(v["views"] >= 3 and v["rms_px"] < 0.5 and v["intrinsics_rms_px"] is None for v in d["per_camera"].values())
    assert sum(v["corners"] for v in d["per_camera"].values()) == sum(e["corners"] for e in d["per_view"])
    assert d["views_used"] == names and d["views_rejected"] == []


def test_two_stage_calibration_recovers_focal_lengths_and_poses(rig_case) -> None:
    """The workflow: intrinsics per camera from close-up views, then the rig from shared views."""
    truth, boards, views, close = rig_case
    intr = {}
    for cam in truth:
        res = calibrate_intrinsics(close[cam.name], RIG_BOARD)
        assert abs(res.K[0, 0] / cam.K[0, 0] - 1) < 0.005 and abs(res.K[1, 1] / cam.K[1, 1] - 1) < 0.005, (cam.name, res.K)
        assert res.rms_px < 0.5
        intr[cam.name] = (res.K, res.dist)
    rig, report = calibrate_rig(views, RIG_BOARD, intr, boards[0])
    pos, rot = _pose_errors(rig, truth)
    assert pos < 0.002 and rot < 0.2, (pos, rot)
    assert report.rms_px < 0.5


def test_rig_intrinsics_from_shared_views_only(rig_case) -> None:
    """Without intrinsics each camera is calibrated from its rig views; far, similar views are weak
    for that, and the report says so (corner coverage)."""
    truth, boards, views, _ = rig_case
    rig, report = calibrate_rig(views, RIG_BOARD, None, boards[0])
    assert report.rms_px < 0.5
    for cam in truth:
        s = report.per_camera[cam.name]
        assert s.intrinsics_rms_px is not None and s.intrinsics_rms_px < 0.5
        assert abs(rig.camera(cam.name).K[0, 0] / cam.K[0, 0] - 1) < 0.06
    assert sum("cells of a 4x4 image grid" in w for w in report.warnings) == 4
    assert all(any(w.startswith(f"camera {c.name}: corners cover") for w in report.warnings) for c in truth)


@pytest.mark.slow
def test_refining_intrinsics_in_the_adjustment_helps(rig_case) -> None:
    truth, boards, views, _ = rig_case
    fixed, _ = calibrate_rig(views, RIG_BOARD, None, boards[0])
    refined, report = calibrate_rig(views, RIG_BOARD, None, boards[0], refine_intrinsics=True)
    assert report.refined_intrinsics and report.rms_px < 0.5

    def focal_error(rig) -> float:
        return max(abs(rig.camera(c.name).K[0, 0] / c.K[0, 0] - 1) for c in truth)

    assert focal_error(refined) < 0.5 * focal_error(fixed)
    assert _pose_errors(refined, truth)[0] < 0.5 * _pose_errors(fixed, truth)[0]


def test_rig_rejects_a_moved_board_and_lone_views(rig_case) -> None:
    """A view where the board moved between cameras is dropped after the adjustment; a view that only
    one camera saw is dropped before it; the poses stay accurate."""
    truth, boards, views, _ = rig_case
    views = {c: list(v) for c, v in views.items()}
    moved = boards[5].copy()
    moved[:3, 3] += [0.01, -0.008, 0.0]  # the board slid 13 mm before cam2's shot
    cam2 = truth[2]
    views["cam2"][5] = BoardViewRenderer(RIG_BOARD, cam2.K, cam2.dist, SIZE, supersample=3).render(cam2.T_cam_world @ moved)
    blank = np.full((480, 640), 128, np.uint8)
    for c in ("cam1", "cam2", "cam3"):
        views[c][7] = blank
    rig, report = calibrate_rig(views, RIG_BOARD, {c.name: (c.K, c.dist) for c in truth}, boards[0])
    reasons = {(r.camera, r.view): r.reason for r in report.rejected}
    assert reasons[("cam0", "7")] == "no other camera saw the board in this view"
    assert reasons[("cam1", "7")] == "no board found"
    assert reasons[("cam2", "5")].startswith("reprojection error after adjustment")
    assert len(reasons) == 5, reasons
    assert "7" not in report.views_used and "5" in report.views_used
    pos, rot = _pose_errors(rig, truth)
    assert pos < 0.002 and rot < 0.2 and report.rms_px < 0.5


def test_rig_in_the_simulation_capture_cameras() -> None:
    """Ground truth from the MuJoCo scene's four capture cameras (1.25 m from the work area, f = 433 px,
    `rig_from_model`), with a 50 x 40 cm board moved around the capture target."""
    truth = rig_from_model(build_scene())
    target = SceneConfig().capture_target
    boards = board_world_poses(SIM_BOARD, 20, seed=1, centre=target, spread=0.2)
    views, _ = render_rig_views(list(truth.cameras), boards, SIM_BOARD)
    rig, report = calibrate_rig(views, SIM_BOARD, {c.name: (c.K, c.dist) for c in truth.cameras}, boards[0])
    pos, rot = _pose_errors(rig, list(truth.cameras))
    assert pos < 0.002 and rot < 0.2, (pos, rot)
    assert report.rms_px < 0.5 and rig.names == truth.names
    assert all(s.views >= 10 for s in report.per_camera.values())


def _add_board(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    """SIM_BOARD as a textured plane on a mocap body (moved per view)."""
    spec.compiler.discardvisual = False  # keep the material (the URDF import discards visual assets)
    rgb = np.repeat(render_board(SIM_BOARD, 200)[:, :, None], 3, 2)
    tex = spec.add_texture(name="charuco", type=mujoco.mjtTexture.mjTEXTURE_2D, width=rgb.shape[1],
                           height=rgb.shape[0], nchannel=3)
    tex.data = rgb.tobytes()
    mat = spec.add_material(name="charuco")
    textures = list(mat.textures)
    textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = "charuco"
    mat.textures = textures
    w, h = SIM_BOARD.size_m
    body = spec.worldbody.add_body(name="charuco_board", mocap=True, pos=[0.5, 0.0, 0.3])
    body.add_geom(name="charuco_board", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[w / 2, h / 2, 0.01],
                  material="charuco", rgba=[1, 1, 1, 1], contype=0, conaffinity=0)


def test_rig_from_mujoco_renders_of_the_capture_cameras() -> None:
    """The board rendered by MuJoCo itself in the scene's four capture cameras, 640 x 480.

    MuJoCo lays a 2-D texture on a plane with the image's first row at the plane's +y edge
    and its columns along +x, so the board frame sits at the geom's (-w/2, +h/2) corner
    with y = -y_geom and z = -z_geom (pinned by the accuracy figures below: a slip of a
    texel or a flipped axis breaks them).
    """
    model = build_scene(additions=[_add_board])
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    truth = rig_from_model(model, data, width=SIZE[0], height=SIZE[1])
    w, h = SIM_BOARD.size_m
    T_geom_board = np.array([[1.0, 0, 0, -w / 2], [0, -1, 0, h / 2], [0, 0, -1, 0], [0, 0, 0, 1]])
    boards = board_world_poses(SIM_BOARD, 20, seed=1, centre=SceneConfig().capture_target, spread=0.2)
    mocap = model.body("charuco_board").mocapid[0]
    try:
        renderer = mujoco.Renderer(model, SIZE[1], SIZE[0])
    except Exception as exc:  # pragma: no cover - depends on the machine's OpenGL
        pytest.skip(f"no offscreen rendering here: {exc}")
    views = {name: [] for name in truth.names}
    with renderer:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        for T in boards:
            T_geom = T @ np.linalg.inv(T_geom_board)
            data.mocap_pos[mocap] = T_geom[:3, 3]
            data.mocap_quat[mocap] = Rotation.from_matrix(T_geom[:3, :3]).as_quat(scalar_first=True)
            mujoco.mj_forward(model, data)
            for name in truth.names:
                renderer.update_scene(data, camera=name)
                views[name].append(cv2.cvtColor(renderer.render(), cv2.COLOR_RGB2GRAY))
    rig, report = calibrate_rig(views, SIM_BOARD, {c.name: (c.K, c.dist) for c in truth.cameras}, boards[0])
    pos, rot = _pose_errors(rig, list(truth.cameras))
    assert pos < 0.002 and rot < 0.2, (pos, rot)
    assert report.rms_px < 0.5
    assert all(s.views >= 10 for s in report.per_camera.values())


def test_rig_world_alignment_follows_the_board_pose(rig_case) -> None:
    """Moving the stated board pose by G moves every camera by G: T_world_cam = T_world_board_ref T_board_cam."""
    truth, boards, views, _ = rig_case
    intr = {c.name: (c.K, c.dist) for c in truth}
    sub = {c: v[:6] for c, v in views.items()}
    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("zyx", [30, -10, 5], degrees=True).as_matrix()
    G[:3, 3] = [0.3, -0.2, 0.1]
    a, _ = calibrate_rig(sub, RIG_BOARD, intr, boards[2], reference_view=2)
    b, _ = calibrate_rig(sub, RIG_BOARD, intr, G @ boards[2], reference_view=2)
    for name in a.names:
        assert np.allclose(G @ a.camera(name).T_world_cam, b.camera(name).T_world_cam, atol=1e-6)


def test_rig_bad_input(rig_case) -> None:
    truth, boards, views, _ = rig_case
    intr = {c.name: (c.K, c.dist) for c in truth}
    uneven = dict(views) | {"cam3": views["cam3"][:-1]}
    with pytest.raises(CalibrationError, match="different numbers of views"):
        calibrate_rig(uneven, RIG_BOARD, intr)
    with pytest.raises(ValidationError, match="not a view name"):
        calibrate_rig(views, RIG_BOARD, intr, reference_view="nope")
    with pytest.raises(ValidationError, match="not a rigid transform"):
        calibrate_rig(views, RIG_BOARD, intr, np.diag([1.0, 1.0, -1.0, 1.0]))
    # A camera that never sees the board together with the others.
    lonely = {c: list(v[:4]) for c, v in views.items()}
    lonely["cam3"] = [None, None, None, None]
    with pytest.raises(CalibrationError, match="no images given"):
        calibrate_rig(lonely, RIG_BOARD, intr)
    blank = np.full((480, 640), 128, np.uint8)
    lonely["cam3"] = [blank] * 4
    with pytest.raises(CalibrationError, match=r"cameras \['cam3'\] never see the board"):
        calibrate_rig(lonely, RIG_BOARD, intr)
    # The reference view must show the board.
    hidden = {c: [blank, *v[1:5]] for c, v in views.items()}
    with pytest.raises(CalibrationError, match="reference view '0': no camera sees the board"):
        calibrate_rig(hidden, RIG_BOARD, intr, reference_view=0)


def test_bundle_adjustment_on_exact_observations() -> None:
    """`project` is cv2.projectPoints; from poses 1-2 cm and 1-2 deg off, the adjustment returns the truth."""
    rng = np.random.default_rng(4)
    truth = rig_truth()
    boards = board_world_poses(RIG_BOARD, 6, seed=2)
    X = RIG_BOARD.corner_points()
    cam_idx, view_idx, obj, img = [], [], [], []
    for i, cam in enumerate(truth):
        for j, T in enumerate(boards):
            Tc = cam.T_cam_world @ T
            uv, _ = cv2.projectPoints(X, cv2.Rodrigues(Tc[:3, :3])[0], Tc[:3, 3], cam.K, cam.dist)
            cam_idx.append(np.full(len(X), i))
            view_idx.append(np.full(len(X), j))
            obj.append(X)
            img.append(uv.reshape(-1, 2))
    obs = Observations(np.concatenate(cam_idx), np.concatenate(view_idx), np.concatenate(obj), np.concatenate(img))
    K = np.stack([c.K for c in truth])
    dist = np.stack([c.dist for c in truth])
    # The projection model against OpenCV's, at the true poses.
    T_cw = np.stack([c.T_cam_world for c in truth])
    Tc = T_cw[obs.camera] @ np.stack(boards)[obs.view]
    mine = project(K[obs.camera], dist[obs.camera], Tc[:, :3, :3], Tc[:, :3, 3], obs.object_points)
    assert np.abs(mine - obs.image_points).max() < 1e-9

    def perturb(T: np.ndarray) -> np.ndarray:
        out = T.copy()
        out[:3, :3] = Rotation.from_rotvec(np.radians(rng.uniform(-2, 2, 3))).as_matrix() @ T[:3, :3]
        out[:3, 3] += rng.uniform(-0.02, 0.02, 3)
        return out

    start_cams = np.stack([perturb(T) for T in T_cw])
    start_boards = np.stack([boards[0]] + [perturb(T) for T in boards[1:]])
    ba = bundle_adjust(obs, K, dist, start_cams, start_boards, reference_view=0)
    assert ba.converged and ba.initial_rms_px > 10 and ba.rms_px < 1e-6
    assert np.abs(ba.T_cam_world - T_cw).max() < 1e-7
    assert np.abs(ba.T_world_board - np.stack(boards)).max() < 1e-7
    assert np.abs(ba.T_world_board[0] - boards[0]).max() < 1e-12  # the reference board is held fixed
