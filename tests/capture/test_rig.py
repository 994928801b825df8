"""Camera rig: JSON format and validation, projection against OpenCV, the release
calibration importer, and the simulation's capture cameras against MuJoCo's renderer."""
from __future__ import annotations

import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering, before mujoco is first imported

import cv2  # noqa: E402
import mujoco
import numpy as np
import pytest

from demodiffusion_core.capture.rig import (
    Camera,
    CameraRig,
    import_release_calibration,
    load_rig,
    save_rig,
)
from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.sim.capture_rig import rig_from_model
from demodiffusion_core.sim.scene import CAPTURE_CAMERAS, build_scene

RELEASE_CALIBRATION = (
    Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "demodiffusion_release" / "camera_calibration"
).resolve()


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) OpenCV-axes camera pose at `eye` looking at `target`."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = eye
    return T


K0 = np.array([[600.0, 0.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])
DIST = np.array([0.11, -0.23, 0.0012, -0.0009, 0.07])


def make_camera(name: str = "cam", **changes) -> Camera:
    fields = dict(name=name, width=640, height=480, K=K0, dist=DIST,
                  T_world_cam=look_at([1.2, -0.5, 0.8], [0.5, 0.0, 0.2]), serial="123")
    fields.update(changes)
    return Camera(**fields)


@pytest.fixture(scope="module")
def release():
    if not RELEASE_CALIBRATION.is_dir():
        pytest.skip(f"release calibration not present at {RELEASE_CALIBRATION}")
    return import_release_calibration(RELEASE_CALIBRATION)


# --------------------------------------------------------------------------- projection


def test_projection_equals_cv2_project_points_with_distortion() -> None:
    cam = make_camera()
    rng = np.random.default_rng(0)
    pts = np.array([0.5, 0.0, 0.2]) + rng.uniform(-0.25, 0.25, (500, 3))
    T = cam.T_cam_world
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    ref, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, T[:3, 3], cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(pts), ref.reshape(-1, 2), atol=1e-9)
    # batched shapes and the rig's stacking
    rig = CameraRig((cam, make_camera("other", T_world_cam=look_at([0.2, 0.9, 0.7], [0.5, 0.0, 0.2]))))
    assert rig.project(pts.reshape(10, 50, 3)).shape == (2, 10, 50, 2)


def test_points_behind_the_camera_project_to_nan() -> None:
    cam = make_camera()
    behind = cam.center - 0.3 * cam.T_world_cam[:3, 2]
    front = cam.center + 0.3 * cam.T_world_cam[:3, 2]
    uv = cam.project(np.stack([behind, front]))
    assert np.isnan(uv[0]).all() and np.isfinite(uv[1]).all()
    assert not cam.in_image(uv[:1])[0]


def test_projection_matrix_matches_undistorted_projection() -> None:
    cam = make_camera(dist=np.zeros(5))
    X = np.array([[0.4, 0.1, 0.3], [0.6, -0.1, 0.1]])
    h = np.c_[X, np.ones(2)] @ cam.projection_matrix.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], cam.project(X), atol=1e-9)


# --------------------------------------------------------------------------- JSON


def test_rig_json_round_trip(tmp_path) -> None:
    rig = CameraRig((make_camera("a"), make_camera("b", serial=None, T_world_cam=look_at([0.2, 0.9, 0.7], [0.5, 0, 0.2]))))
    path = save_rig(rig, tmp_path / "sub" / "rig.json")
    data = json.loads(path.read_text())
    assert data["world"] == "robot_base" and [c["name"] for c in data["cameras"]] == ["a", "b"]
    assert "serial" in data["cameras"][0] and "serial" not in data["cameras"][1]
    for back in (load_rig(path), load_rig(path.read_bytes())):
        assert back.names == ("a", "b") and back.world == "robot_base"
        for c0, c1 in zip(rig.cameras, back.cameras):
            for attr in ("K", "dist", "T_world_cam"):
                np.testing.assert_array_equal(getattr(c0, attr), getattr(c1, attr))
            assert (c0.width, c0.height, c0.serial) == (c1.width, c1.height, c1.serial)
    assert not list(path.parent.glob(".*.tmp"))  # atomic write leaves no temp file


def _rig_dict(**camera_changes) -> dict:
    cam = make_camera().to_dict()
    cam.update(camera_changes)
    return {"world": "robot_base", "cameras": [cam]}


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"K": [[0.0, 0, 320], [0, 600, 240], [0, 0, 1]]}, "focal lengths"),
        ({"K": [[600.0, 0, 320], [0, 600, 240], [0, 0, 2]]}, "upper-triangular"),
        ({"K": [[600.0, 0], [0, 600]]}, r"shape \(2, 2\), expected \(3, 3\)"),
        ({"dist": [0.1, 0.2]}, r"dist: shape \(2,\), expected \(5\)"),
        ({"T_world_cam": (np.diag([1.1, 1.0, 1.0, 1.0])).tolist()}, "from orthonormal"),
        ({"T_world_cam": (np.diag([-1.0, 1.0, 1.0, 1.0])).tolist()}, r"det -1"),
        ({"T_world_cam": [[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]}, "last row"),
        ({"width": 0}, "width: 0, expected a positive integer"),
        ({"height": 480.5}, "height: 480.5"),
        ({"name": ""}, "non-empty string"),
    ],
)
def test_bad_camera_fields_are_named(tmp_path, changes, match) -> None:
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(_rig_dict(**changes)))
    with pytest.raises((ValidationError, DemoFormatError), match=match):
        load_rig(path)


def test_missing_keys_duplicates_and_bad_files(tmp_path) -> None:
    cam = make_camera().to_dict()
    del cam["T_world_cam"], cam["K"]
    with pytest.raises(DemoFormatError, match=r"cameras\[0\] lacks \['K', 'T_world_cam'\]"):
        CameraRig.from_dict({"cameras": [cam]})
    dup = {"cameras": [make_camera("x").to_dict(), make_camera("x").to_dict()]}
    with pytest.raises(DemoFormatError, match=r"duplicate names \['x'\]"):
        CameraRig.from_dict(dup)
    with pytest.raises(DemoFormatError, match="'cameras' is"):
        CameraRig.from_dict({"cameras": []})
    with pytest.raises(DemoFormatError, match="expected an object"):
        CameraRig.from_dict([1, 2])
    with pytest.raises(DemoFormatError, match="not JSON"):
        load_rig(b"{not json")
    with pytest.raises(DemoFormatError, match="no such rig file"):
        load_rig(tmp_path / "absent.json")
    rig = CameraRig((make_camera("a"),))
    with pytest.raises(ValidationError, match=r"'zzz' is not in the rig, expected one of \['a'\]"):
        rig.camera("zzz")


# --------------------------------------------------------------------------- release


def test_release_calibration_imports_with_a_repair_report(release, real_demo_path) -> None:
    rig, repairs = release
    assert rig.names == ("cam1", "cam2", "cam3", "cam4") and rig.world == "robot_base"
    assert [r.camera for r in repairs] == list(rig.names)
    assert rig.camera("cam1").serial == "220422302129"  # from the release's camera.yaml
    for cam, rep in zip(rig.cameras, repairs):
        assert rep.determinant < 0  # the stored frames are left-handed
        assert 0.25 < rep.orthonormality_error < 0.65
        assert rep.axis_change_deg[0] == pytest.approx(0.0, abs=1e-9)  # x is kept
        assert max(rep.axis_change_deg) < 20.0
        R = cam.T_world_cam[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        assert cam.K[0, 0] > 300 and (cam.width, cam.height) == (640, 480)
    # The real demo is in front of every camera, and most of it lands in every image.
    hand = np.load(real_demo_path)
    for cam in rig.cameras:
        assert (cam.to_camera(hand)[..., 2] > 0.2).all(), cam.name
        assert cam.in_image(cam.project(hand)).mean() > 0.5, cam.name


def test_release_importer_rejects_a_wrong_folder(tmp_path) -> None:
    with pytest.raises(DemoFormatError, match="not a folder"):
        import_release_calibration(tmp_path / "nope")
    with pytest.raises(DemoFormatError, match="no camK_intrinsics.npy"):
        import_release_calibration(tmp_path)
    np.save(tmp_path / "cam1_intrinsics.npy", K0)
    with pytest.raises(DemoFormatError, match="no cam1_extrinsics.npy"):
        import_release_calibration(tmp_path)


# --------------------------------------------------------------------------- simulation


def _add_marker(spec: mujoco.MjSpec, config) -> None:
    body = spec.worldbody.add_body(name="marker", pos=[0.55, 0.05, 0.25])
    body.add_geom(name="marker_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.006, 0, 0],
                  rgba=[1, 0, 0, 1])  # collidable: the scene discards visual-only geoms


def test_sim_rig_projects_where_mujoco_renders() -> None:
    """The marker's pixel centroid in MuJoCo's segmentation render is its projection."""
    model = build_scene(additions=[_add_marker])
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    width, height = 320, 240
    rig = rig_from_model(model, data, width=width, height=height)
    assert rig.names == CAPTURE_CAMERAS
    geom = model.geom("marker_geom").id
    centre = data.xpos[model.body("marker").id]
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as exc:  # pragma: no cover - depends on the machine's OpenGL
        pytest.skip(f"no offscreen rendering here: {exc}")
    with renderer:
        renderer.enable_segmentation_rendering()
        for cam in rig.cameras:
            renderer.update_scene(data, camera=cam.name)
            seg = renderer.render()[..., 0]
            vs, us = np.nonzero(seg == geom)
            assert len(us) > 3, cam.name
            uv = cam.project(centre)
            assert np.hypot(us.mean() - uv[0], vs.mean() - uv[1]) < 0.5, cam.name


def test_skewed_intrinsics_are_rejected_with_the_reason() -> None:
    K = [[600.0, 5.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]]
    with pytest.raises(ValidationError, match="skew"):
        Camera("skewed", 640, 480, K, np.zeros(5), np.eye(4))
