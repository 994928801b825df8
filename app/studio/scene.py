"""The studio's 3D scene: robot, task scene, cameras, hand and the two paths.

What is drawn (node names in brackets; world = robot base frame, metres):
- the Panda from its URDF (viser's `ViserUrdf`) [/robot], posed by `set_frame`;
- the demo's task scene: the table and objects, MuJoCo geoms at their world poses
  [/task/...], and a grid at the floor;
- the capture cameras as frustums from the rig [/cameras/<name>];
- the hand skeleton at the current time: keypoints and bones [/hand/...];
- the retargeted TCP path dotted [/paths/retargeted], gripper-closed frames as larger
  orange dots [/paths/retargeted_closed];
- the refined TCP path solid [/paths/refined], gripper-closed segments thicker and
  purple [/paths/refined_closed];
- a faint cloud of base-policy samples [/paths/policy_samples] (the policy's prior),
  its gripper-closed frames as larger dark-grey dots [/paths/policy_samples_closed];
- the TCP's current pose [/tcp].

All methods are thread-safe (timeline, preview worker and callbacks draw from their
own threads). `refined_points` is the refined path as last drawn, for tests.
"""
from __future__ import annotations

import threading
from pathlib import Path

import demodiffusion_core.sim  # noqa: F401  (first: it selects headless EGL before mujoco loads)
import mujoco
import numpy as np
import viser
from viser.extras import ViserUrdf

from app.studio.geoms import add_primitives, scene_primitives
from app.studio.track import Track
from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.evaluation import path_style as style
from demodiffusion_core.robot.model import panda_urdf_path
from demodiffusion_core.sim.capture_rig import rig_from_model
from demodiffusion_core.sim.hand_model import CHAINS
from demodiffusion_core.sim.scene import SceneConfig
from demodiffusion_core.sim.task import TaskEnv, layout_from_dict
from demodiffusion_core.sim.tasks import make_task

#: Bones of the hand skeleton: consecutive keypoints along each finger's chain, and
#: the knuckle line (index, middle, ring, pinky bases).
HAND_BONES: tuple[tuple[int, int], ...] = tuple(
    (a, b) for chain in CHAINS for a, b in zip(chain[:-1], chain[1:])
) + ((5, 9), (9, 13), (13, 17))
#: A gripper command at or above this is drawn closed (the executor's binarization).
CLOSED_AT = 0.5

RETARGETED_RGB = style.RETARGETED
REFINED_RGB = style.REFINED
CLOSED_RGB = style.RETARGETED_CLOSED
REFINED_CLOSED_RGB = style.REFINED_CLOSED
EXECUTED_RGB = style.EXECUTED
EXECUTED_CLOSED_RGB = style.EXECUTED_CLOSED
HAND_RGB = style.HAND
PRIOR_RGB = style.PRIOR
PRIOR_CLOSED_RGB = style.PRIOR_CLOSED


def _swatch(rgb: tuple[int, int, int], dot: bool) -> str:
    shape = "border-radius:50%;width:9px;height:9px" if dot else "width:18px;height:4px"
    return f'<span style="display:inline-block;{shape};background:rgb{rgb};margin-right:6px"></span>'


def legend_html() -> str:
    """The one legend of the 3D view's paths (the colours drawn, from this module)."""
    rows = [(_swatch(RETARGETED_RGB, True), "retargeted TCP path (the demo, kinematic)"),
            (_swatch(CLOSED_RGB, True), "retargeted, gripper closed"),
            (_swatch(REFINED_RGB, False), "refined preview (the k and seed: see 'drawn')"),
            (_swatch(REFINED_CLOSED_RGB, False), "refined, gripper closed (thicker)"),
            (_swatch(EXECUTED_RGB, False), "executed path of a rollout (live or replayed)"),
            (_swatch(EXECUTED_CLOSED_RGB, False), "executed, gripper closed (thicker)"),
            (_swatch(PRIOR_RGB, True), "base-policy prior cloud (k = 1, five seeds)"),
            (_swatch(PRIOR_CLOSED_RGB, True), "prior cloud, gripper closed (larger)"),
            (_swatch(HAND_RGB, True), "human hand at the current frame")]
    body = "".join(f'<div style="font-size:12px;line-height:18px">{s}{t}</div>' for s, t in rows)
    return f'<div id="path-legend" style="padding:2px 8px">{body}</div>'


def segments(points: np.ndarray) -> np.ndarray:
    """(N - 1, 2, 3) line segments joining consecutive (N, 3) points."""
    p = np.asarray(points, dtype=np.float32)
    return np.stack([p[:-1], p[1:]], axis=1) if len(p) > 1 else np.zeros((0, 2, 3), np.float32)


def _pose_matrix(position: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat_wxyz, dtype=np.float64))
    T[:3, :3], T[:3, 3] = mat.reshape(3, 3), position
    return T


def _in_body(p, T_world_body: np.ndarray):  # noqa: ANN001, ANN202 - a geoms.Primitive
    """The primitive with its pose expressed in its body's frame."""
    import dataclasses

    local = np.linalg.inv(T_world_body) @ _pose_matrix(p.position, p.quat_wxyz)
    return dataclasses.replace(p, position=local[:3, 3].copy(), quat_wxyz=_quat_wxyz(local[:3, :3]))


def _subtrees(model: mujoco.MjModel, bodies: dict) -> dict[str, list[str]]:
    """Top-level body name -> the drawn bodies in its subtree (itself first)."""
    out: dict[str, list[str]] = {}
    for name in bodies:
        bid = model.body(name).id
        while int(model.body_parentid[bid]) != 0:
            bid = int(model.body_parentid[bid])
        out.setdefault(model.body(bid).name, []).append(name)
    return {root: sorted(names, key=lambda b: b != root) for root, names in out.items()}


def _quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.asarray(rotation, dtype=np.float64).ravel())
    return quat


class StudioScene:
    """The 3D view of one viser server (shared by every connected browser).

    Args:
        server: the viser server to draw into.
        urdf_path: the Panda URDF (default: example-robot-data's, the project's one model).
    """

    def __init__(self, server: viser.ViserServer, urdf_path: Path | None = None) -> None:
        self._server = server
        self._scene = server.scene
        self._lock = threading.RLock()
        self._track: Track | None = None
        self._task_nodes: list[viser.SceneNodeHandle] = []
        self._body_nodes: dict[str, viser.SceneNodeHandle] = {}
        #: top-level body -> the bodies it carries (itself first), and every body's pose as
        #: the layout put it (`move_object` moves a placed object's whole subtree).
        self._subtrees: dict[str, list[str]] = {}
        self._laid_out: dict[str, np.ndarray] = {}
        #: body -> (4, 4) world pose drawn now (for tests).
        self.object_poses_shown: dict[str, np.ndarray] = {}
        self._camera_nodes: list[viser.SceneNodeHandle] = []
        self.refined_points = np.zeros((0, 2, 3), np.float32)
        #: (camera position, look_at) of the last `frame_points`.
        self.framed: tuple | None = None
        #: whether the solid path drawn is a rollout's executed path (else a refined preview).
        self.drawn_executed = False
        self.redraws = 0
        self.task_primitives = 0
        #: hand teleop: the live hand's (keypoints, bones) nodes while a session draws it ...
        self._teleop_hand: tuple = ()
        #: ... and the (N, 3) keypoints drawn now (None: not drawn).
        self.teleop_hand_shown: np.ndarray | None = None
        self.shown_rig: CameraRig | None = None
        self._scene.set_up_direction("+z")
        self._scene.add_grid("/floor", width=3.0, height=3.0, cell_size=0.1, section_size=0.5,
                             position=(0.35, 0.0, SceneConfig().table.top_z - 0.75))
        self.robot = ViserUrdf(server, urdf_path or panda_urdf_path(), root_node_name="/robot")
        self.robot.update_cfg(np.zeros(8))
        self._tcp = self._scene.add_frame("/tcp", axes_length=0.06, axes_radius=0.004, visible=False)
        self._hand_points = self._scene.add_point_cloud(
            "/hand/keypoints", np.zeros((1, 3), np.float32), HAND_RGB, point_size=0.012,
            point_shape="circle", precision="float32", visible=False)
        self._hand_bones = self._scene.add_line_segments(
            "/hand/bones", np.zeros((1, 2, 3), np.float32), HAND_RGB, thickness=0.005, visible=False)
        self._retargeted = self._points_node("/paths/retargeted", RETARGETED_RGB, 0.008)
        self._retargeted_closed = self._points_node("/paths/retargeted_closed", CLOSED_RGB, 0.014)
        self._prior = self._points_node("/paths/policy_samples", PRIOR_RGB, 0.004)
        self._prior_closed = self._points_node("/paths/policy_samples_closed", PRIOR_CLOSED_RGB, 0.008)
        self._refined = self._segments_node("/paths/refined", REFINED_RGB, 0.004)
        self._refined_closed = self._segments_node("/paths/refined_closed", REFINED_CLOSED_RGB, 0.009)

    # ------------------------------------------------------------------ nodes

    def _points_node(self, name: str, rgb: tuple[int, int, int], size: float) -> viser.PointCloudHandle:
        return self._scene.add_point_cloud(name, np.zeros((1, 3), np.float32), rgb, point_size=size,
                                           point_shape="circle", precision="float32", visible=False)

    def _segments_node(self, name: str, rgb: tuple[int, int, int], thickness: float) -> viser.LineSegmentsHandle:
        return self._scene.add_line_segments(name, np.zeros((1, 2, 3), np.float32), rgb,
                                             thickness=thickness, visible=False)

    @staticmethod
    def _set_points(node: viser.PointCloudHandle, points: np.ndarray) -> None:
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        points = points[np.isfinite(points).all(axis=1)]
        node.visible = len(points) > 0
        if len(points):
            node.points = points

    @staticmethod
    def _set_segments(node: viser.LineSegmentsHandle, segs: np.ndarray, rgb: tuple[int, int, int] | None = None) -> None:
        segs = np.asarray(segs, dtype=np.float32).reshape(-1, 2, 3)
        segs = segs[np.isfinite(segs).all(axis=(1, 2))]
        node.visible = len(segs) > 0
        if len(segs):
            node.points = segs
            if rgb is not None:
                node.colors = np.broadcast_to(np.asarray(rgb, dtype=np.uint8), segs.shape).copy()

    # ------------------------------------------------------------------ task scene and rig

    def show_task_scene(self, task: str, layout: dict) -> CameraRig:
        """Draw `task`'s objects laid out as `layout` (a `layout_to_dict` dict).

        Returns the scene's simulated capture rig (exact ground truth), to show when a
        demo has no rig of its own."""
        env = TaskEnv(make_task(task), layout_from_dict(layout))
        try:
            env.reset()
            primitives = scene_primitives(env.model, env.data)
            rig = rig_from_model(env.model, env.data)
            bodies = {p.body: _pose_matrix(env.data.xpos[env.model.body(p.body).id],
                                           env.data.xquat[env.model.body(p.body).id]) for p in primitives}
            subtrees = _subtrees(env.model, bodies)
        finally:
            env.close()
        with self._lock, self._server.atomic():
            for node in self._task_nodes:
                node.remove()
            # One frame per body at its pose, its geoms inside at their pose in the body:
            # a replay moves the bodies (`set_object_poses`), the lid turns with its frame.
            self._task_nodes, self._body_nodes = [], {}
            for body, T in bodies.items():
                frame = self._scene.add_frame(f"/task/{body}", show_axes=False, position=tuple(T[:3, 3]),
                                              wxyz=tuple(_quat_wxyz(T[:3, :3])))
                self._task_nodes.append(frame)
                self._body_nodes[body] = frame
                local = [_in_body(p, T) for p in primitives if p.body == body]
                add_primitives(self._scene, f"/task/{body}", local)  # removed with their body's frame
        self.task_primitives = len(primitives)
        self.object_poses_shown = {b: T.copy() for b, T in bodies.items()}
        self._subtrees, self._laid_out = subtrees, {b: T.copy() for b, T in bodies.items()}
        return rig

    def move_object(self, body: str, delta: np.ndarray) -> None:
        """Move the top-level `body` and what it carries (a laptop and its lid) by the
        world transform `delta` (4, 4) from where the layout put them (a placement
        being dragged); a body not drawn is skipped."""
        laid = self._laid_out
        self.set_object_poses({b: np.asarray(delta) @ laid[b] for b in self._subtrees.get(body, ()) if b in laid})

    def set_object_poses(self, poses: dict[str, np.ndarray]) -> None:
        """Move the task's bodies to world poses (body -> (4, 4)); unknown bodies are skipped."""
        with self._lock, self._server.atomic():
            for body, T in poses.items():
                node = self._body_nodes.get(body)
                if node is None:
                    continue
                T = np.asarray(T, dtype=np.float64)
                node.position = tuple(T[:3, 3])
                node.wxyz = tuple(_quat_wxyz(T[:3, :3]))
                self.object_poses_shown[body] = T.copy()

    def show_rig(self, rig: CameraRig | None, scale: float = 0.12) -> None:
        """Draw each camera of `rig` as a frustum with its name (none when rig is None)."""
        self.shown_rig = rig
        with self._lock, self._server.atomic():
            for node in self._camera_nodes:
                node.remove()
            self._camera_nodes = []
            for cam in rig.cameras if rig is not None else ():
                fov = 2.0 * np.arctan2(cam.height / 2.0, float(cam.K[1, 1]))
                pose = dict(position=tuple(cam.T_world_cam[:3, 3]), wxyz=tuple(_quat_wxyz(cam.T_world_cam[:3, :3])))
                self._camera_nodes.append(self._scene.add_camera_frustum(
                    f"/cameras/{cam.name}", fov=float(fov), aspect=cam.width / cam.height, scale=scale,
                    thickness=0.004, color=(60, 60, 60), **pose))
                self._camera_nodes.append(self._scene.add_label(
                    f"/cameras/{cam.name}_label", cam.name, position=pose["position"]))

    # ------------------------------------------------------------------ paths

    def show_paths(
        self,
        retargeted_tcp: np.ndarray,
        retargeted_closing: np.ndarray,
        refined_tcp: np.ndarray | None = None,
        refined_closing: np.ndarray | None = None,
        policy_samples: list[np.ndarray] | None = None,
        policy_samples_closing: list[np.ndarray] | None = None,
        *,
        executed: bool = False,
    ) -> None:
        """Draw the retargeted path (dotted) and, if given, the refined one (solid).

        Args:
            retargeted_tcp: (T, 3) metres; retargeted_closing: (T,) in [0, 1].
            refined_tcp: (T', 3) metres; refined_closing: (T',) in [0, 1].
            policy_samples: (T_i, 3) paths of base-policy samples (the faint cloud), metres;
            policy_samples_closing: their (T_i,) gripper closing in [0, 1] (closed frames
                drawn larger and darker), or None.
        """
        ret = np.asarray(retargeted_tcp, dtype=np.float32).reshape(-1, 3)
        ret_closed = np.asarray(retargeted_closing, dtype=np.float64).reshape(-1) >= CLOSED_AT
        with self._lock, self._server.atomic():
            self._set_points(self._retargeted, ret)
            self._set_points(self._retargeted_closed, ret[ret_closed])
            if refined_tcp is not None:
                self._draw_refined(refined_tcp, refined_closing, executed=executed)
            if policy_samples is not None:
                self._draw_prior(policy_samples, policy_samples_closing)

    def show_refined(self, refined_tcp: np.ndarray, refined_closing: np.ndarray | None,
                     policy_samples: list[np.ndarray] | None = None,
                     policy_samples_closing: list[np.ndarray] | None = None) -> None:
        """Redraw only the refined path (and the prior cloud): what the s*/S slider changes."""
        with self._lock, self._server.atomic():
            self._draw_refined(refined_tcp, refined_closing)
            if policy_samples is not None:
                self._draw_prior(policy_samples, policy_samples_closing)

    def _draw_prior(self, policy_samples: list[np.ndarray], closing: list[np.ndarray] | None) -> None:
        """The prior cloud: every sample's (T_i, 3) points, its closed frames (closing >=
        CLOSED_AT, when given) also drawn larger and darker."""
        paths = [np.asarray(s, dtype=np.float32).reshape(-1, 3) for s in policy_samples]
        self._set_points(self._prior, np.concatenate(paths) if paths else np.zeros((0, 3)))
        closed = [p[np.asarray(c, dtype=np.float64).reshape(-1)[:len(p)] >= CLOSED_AT]
                  for p, c in zip(paths, closing or [])]
        self._set_points(self._prior_closed, np.concatenate(closed) if closed else np.zeros((0, 3)))

    def _draw_refined(self, refined_tcp: np.ndarray, refined_closing: np.ndarray | None, *,
                      executed: bool = False) -> None:
        """The solid path: a refined preview, or (`executed`) a rollout's executed path,
        each in its own colours (`path_style`)."""
        ref = np.asarray(refined_tcp, dtype=np.float32).reshape(-1, 3)
        segs = segments(ref)
        self._set_segments(self._refined, segs, EXECUTED_RGB if executed else REFINED_RGB)
        if refined_closing is not None and len(segs):
            closed = np.asarray(refined_closing, dtype=np.float64).reshape(-1) >= CLOSED_AT
            self._set_segments(self._refined_closed, segs[closed[:-1] & closed[1:]],
                               EXECUTED_CLOSED_RGB if executed else REFINED_CLOSED_RGB)
        else:
            self._set_segments(self._refined_closed, np.zeros((0, 2, 3)))
        self.refined_points = segs
        self.drawn_executed = executed
        self.redraws += 1

    def frame_points(self, points: np.ndarray, direction: tuple[float, float, float] = (1.0, -0.25, 0.6)) -> tuple:
        """Point every browser's camera (and new ones') at `points` (N, 3), from
        `direction` (in front of the robot, above), near enough that they fill the view.
        Returns (position, look_at)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        if len(p) == 0:
            return None, None
        lo, hi = p.min(axis=0), p.max(axis=0)
        centre = (lo + hi) / 2
        radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.1)
        d = np.asarray(direction, dtype=np.float64)
        position = centre + d / np.linalg.norm(d) * (2.6 * radius + 0.25)  # about 50 deg of view for the path
        look_at, position = tuple(float(v) for v in centre), tuple(float(v) for v in position)
        self._server.initial_camera.look_at = look_at
        self._server.initial_camera.position = position
        for client in list(self._server.get_clients().values()):
            try:
                client.camera.look_at = look_at
                client.camera.position = position
            except Exception:  # a client that just went away
                pass
        self.framed = (position, look_at)
        return position, look_at

    def clear_demo(self) -> None:
        """Nothing selected: no paths, no hand, no TCP marker, no task objects."""
        with self._lock, self._server.atomic():
            for node in (self._retargeted, self._retargeted_closed):
                node.visible = False
            for node in self._task_nodes:
                node.remove()
            self._task_nodes, self._body_nodes = [], {}
        self.hide_refined()
        self.set_track(None)

    def hide_refined(self) -> None:
        with self._lock:
            self._refined.visible = False
            self._refined_closed.visible = False
            self._prior.visible = False
            self._prior_closed.visible = False
            self.refined_points = np.zeros((0, 2, 3), np.float32)

    # ------------------------------------------------------------------ the timeline

    @property
    def track(self) -> Track | None:
        return self._track

    def set_track(self, track: Track | None) -> None:
        """What `set_frame` shows; the robot goes to the first frame."""
        with self._lock:
            self._track = track
            if track is None:
                self._tcp.visible = False
                self._hand_points.visible = self._hand_bones.visible = False
                return
        self.set_frame(0)

    def set_frame(self, index: int) -> int:
        """Pose the robot, the TCP marker and the hand at frame `index` of the track
        (clamped); returns the frame shown."""
        with self._lock:
            track = self._track
            if track is None:
                return 0
            i = int(np.clip(index, 0, track.num_frames - 1))
            with self._server.atomic():
                self.robot.update_cfg(np.append(track.q[i], track.finger[i]))
                self._tcp.position = tuple(track.tcp[i])
                self._tcp.visible = True
                self._draw_hand(None if track.hand is None else track.hand[i])
                if track.objects:
                    self.set_object_poses({body: poses[i] for body, poses in track.objects.items()})
            return i

    def show_live(self, q: np.ndarray, finger_m: float, executed_tcp: np.ndarray, executed_closing: np.ndarray) -> None:
        """A running rollout: the robot at joints `q` (7,) with fingers at `finger_m`
        metres, and the TCP path executed so far (N, 3) drawn as the refined path."""
        with self._lock, self._server.atomic():
            self.robot.update_cfg(np.append(np.asarray(q, dtype=np.float64), finger_m))
            self._tcp.position = tuple(np.asarray(executed_tcp)[-1])
            self._draw_refined(executed_tcp, executed_closing, executed=True)

    def show_teleop_hand(self, keypoints: np.ndarray | None) -> None:
        """Hand teleop: the live triangulated hand skeleton, keypoints (21, 3) in metres
        (NaN where not valid: not drawn); None removes it (the session ended)."""
        with self._lock, self._server.atomic():
            if keypoints is None:
                for node in self._teleop_hand:
                    node.remove()
                self._teleop_hand, self.teleop_hand_shown = (), None
                return
            if not self._teleop_hand:
                self._teleop_hand = (self._points_node("/teleop/hand/keypoints", HAND_RGB, 0.012),
                                     self._segments_node("/teleop/hand/bones", HAND_RGB, 0.005))
            kp = np.asarray(keypoints, dtype=np.float64).reshape(-1, 3)
            self._draw_skeleton(*self._teleop_hand, kp)
            self.teleop_hand_shown = kp[np.isfinite(kp).all(axis=1)]

    def _draw_hand(self, keypoints: np.ndarray | None) -> None:
        if keypoints is None or not np.isfinite(keypoints).any():
            self._hand_points.visible = self._hand_bones.visible = False
            return
        self._draw_skeleton(self._hand_points, self._hand_bones, keypoints)

    def _draw_skeleton(self, points: viser.PointCloudHandle, bones: viser.LineSegmentsHandle,
                       keypoints: np.ndarray) -> None:
        """A hand's (21, 3) keypoints (metres; NaN ones not drawn) and its HAND_BONES."""
        self._set_points(points, keypoints)
        self._set_segments(bones, np.array([[keypoints[a], keypoints[b]] for a, b in HAND_BONES]))
