"""The MCAP log of one rollout: written while it runs, read back for replay and tests.

`RolloutLogger` hooks into `rollout.execute` (`on_step`, `on_replan`) and streams, with
S = the episode's control steps and R its re-plans:

| topic                    | schema                    | messages                         |
|--------------------------|---------------------------|----------------------------------|
| /joint_states            | demodiffusion.JointState  | S + 1 (after the reset, each step)|
| /tf                      | foxglove.FrameTransforms  | S + 1 (every Panda link, FK)     |
| /action                  | demodiffusion.Action      | S (the action sent at each step) |
| /plan                    | demodiffusion.Plan        | R (retargeted + refined chunk)   |
| /camera/<name>/image     | foxglove.CompressedImage  | ceil((S + 1) / image_every) each |
| /scene/hand              | foxglove.SceneUpdate      | S + 1 when a hand is given       |
| /scene/paths             | foxglove.SceneUpdate      | 1 + R + 1 when finished (else 1 + R) |
| /scene/objects           | foxglove.SceneUpdate      | 1 + 1 when finished, with a world source |
| /objects/joints          | demodiffusion.ObjectJoints| S + 1 with a world source        |
| /result                  | demodiffusion.Result      | 1 when finished, 0 if cut        |

With a `world` source (`WorldSource`: the task's objects, from the simulator or any
other robot environment), /tf also carries one frame per object body,
"object/<body>" under "robot_base", and /scene/objects draws each body's geometry in
its own frame (frame-locked entities: Foxglove moves them with /tf), so a replay shows
the lid closing or staying open; /objects/joints has the articulations (hinge angles,
rad; slides, m). The last /scene/objects message carries the result marker: a text
"success" / "failure" above the scene.

Metadata records: "rollout" (`RolloutMetadata`) at the start; "result" at `finish`;
"aborted" (the error) when the `with` block exits by an exception (a cancelled job).
Attachment: "hand_keypoints.npy" (T, 21, 3), the demo hand in the release format.

Message times (`log_time`) are the wall clock at the start plus the simulation time
since the reset, so Foxglove replays at the robot's own pace; every JSON message also
carries `time`, seconds since the reset. Frames: "robot_base" (world = robot base).
"""
from __future__ import annotations

import io
import json
import math
import os
import time
from collections import deque
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Sequence

import numpy as np
import pinocchio as pin

from demodiffusion_core.checks import check_unit_interval
from demodiffusion_core.demo import RobotDemo
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.evaluation import path_style as style
from demodiffusion_core.hand.chains import CHAINS
from demodiffusion_core.logs.mcap_io import (
    McapContents,
    McapLogError,
    McapLogWriter,
    color,
    points3,
    quaternion_xyzw,
    read_mcap,
    scene_entity,
    timestamp,
    vector3,
)
from demodiffusion_core.robot.actions import DROID_RATE_HZ, integrate
from demodiffusion_core.robot.interface import POLICY_CAMERAS, EnvObservation
from demodiffusion_core.robot.model import FINGER_JOINTS, PandaModel
from demodiffusion_core.rollout import METHODS, Episode, ExecutorConfig, ReplanRecord
from demodiffusion_core.types import NUM_KEYPOINTS, ActionChunk, HandTrajectory

LOG_FILE_NAME = "rollout.mcap"
BASE_FRAME = "robot_base"
TOPIC_JOINTS = "/joint_states"
TOPIC_TF = "/tf"
TOPIC_ACTION = "/action"
TOPIC_PLAN = "/plan"
TOPIC_HAND = "/scene/hand"
TOPIC_PATHS = "/scene/paths"
TOPIC_RESULT = "/result"
#: Finger travel per finger (metres) at a fully open gripper, along +y (left finger)
#: and -y (right finger) of `panda_hand`, as the URDF's prismatic finger joints say.
FINGER_TRAVEL = 0.04
#: Entity ids on /scene/paths.
PATH_DEMO, PATH_EXECUTED, PATH_PLAN_RETARGETED, PATH_PLAN_REFINED = (
    "demo_retargeted", "executed", "plan_retargeted", "plan_refined")


def camera_topic(camera: str) -> str:
    return f"/camera/{camera}/image"


def log_path_for(rollout_dir: str | os.PathLike) -> Path:
    """Where a rollout folder keeps its MCAP log."""
    return Path(rollout_dir) / LOG_FILE_NAME


# ---------------------------------------------------------------- JSON schemas

def _vec(n: int, what: str) -> dict:
    return {"type": "array", "items": {"type": ["number", "null"]}, "minItems": n, "maxItems": n, "description": what}


def _matrix(cols: int, what: str) -> dict:
    return {"type": "array", "items": _vec(cols, ""), "description": what}


def _schema(title: str, description: str, properties: dict) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": properties,
            "required": list(properties)}


_TIME = {"type": "number", "description": "seconds since the episode's reset (simulation clock)"}
SCHEMAS: dict[str, dict] = {
    "demodiffusion.JointState": _schema("demodiffusion.JointState", "Robot state after the reset and after each step", {
        "time": _TIME, "step": {"type": "integer", "description": "control steps taken so far"},
        "q": _vec(7, "arm joint positions, rad"), "dq": _vec(7, "arm joint velocities, rad/s"),
        "gripper": {"type": "number", "description": "gripper opening in [0, 1], 1 = open"},
        "tcp_position": _vec(3, "TCP position in robot_base, m"),
        "tcp_quat_wxyz": _vec(4, "TCP orientation in robot_base")}),
    "demodiffusion.Action": _schema("demodiffusion.Action", "The DROID action sent at one control step", {
        "time": _TIME, "step": {"type": "integer", "description": "index of the step this action drives"},
        "action": _vec(8, "7 joint velocities (rad/s) + gripper closing (1 = closed)")}),
    "demodiffusion.Plan": _schema("demodiffusion.Plan", "One re-plan of the closed-loop executor", {
        "time": _TIME, "frame": {"type": "integer", "description": "demo frame t at the re-plan"},
        "plan_seconds": {"type": "number", "description": "wall time of chunk building + refinement"},
        "retargeted": _matrix(8, "(H, 8) chunk from the current state toward the demo"),
        "refined": _matrix(8, "(H, 8) chunk after refinement"),
        "executed": _matrix(8, "(n, 8) actions sent (gripper binarized)")}),
    "demodiffusion.ObjectJoints": _schema("demodiffusion.ObjectJoints", "The task objects' articulations", {
        "time": _TIME, "step": {"type": "integer", "description": "control steps taken so far"},
        "joints": {"type": "object", "additionalProperties": {"type": "number"},
                   "description": "joint name -> position (hinge: rad, slide: m)"}}),
    "demodiffusion.Result": _schema("demodiffusion.Result", "How the rollout ended", {
        "time": _TIME, "success": {"type": "boolean"}, "steps": {"type": "integer"},
        "replans": {"type": "integer"}, "seconds": {"type": "number", "description": "wall time of the episode"}}),
}


#: Our own JSON topics and their schema names.
JSON_TOPICS: tuple[tuple[str, str], ...] = (
    (TOPIC_JOINTS, "demodiffusion.JointState"), (TOPIC_ACTION, "demodiffusion.Action"),
    (TOPIC_PLAN, "demodiffusion.Plan"), (TOPIC_RESULT, "demodiffusion.Result"))
TOPIC_OBJECTS = "/scene/objects"
TOPIC_OBJECT_JOINTS = "/objects/joints"
#: Prefix of the object frames on /tf.
OBJECT_FRAME_PREFIX = "object/"
#: Entity id of the result marker on /scene/objects.
RESULT_MARKER = "result"


@dataclass(frozen=True, eq=False)
class ObjectShape:
    """One geometric primitive of a task object, in its body's frame.

    Attributes:
        kind: "box" (size = half-extents), "sphere" (size[0] = radius), "cylinder" /
            "capsule" (size = radius, half-length), "ellipsoid" (half-axes), "mesh".
        size: (3,) metres, MuJoCo's convention above.
        pose: (4, 4) in the body frame.
        rgba: (4,) in [0, 1].
        vertices, faces: (V, 3) metres in the shape's frame and (F, 3) indices, for meshes.
    """

    kind: str
    size: np.ndarray
    pose: np.ndarray
    rgba: tuple[float, float, float, float]
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None


class WorldSource(Protocol):
    """The task objects of a robot environment, for the log (the simulator provides
    one; the log never imports it).

    `shapes()`: body name -> its shapes (called once, at the start);
    `poses()`: body name -> (4, 4) world pose now; `joints()`: joint name -> position."""

    def shapes(self) -> dict[str, list[ObjectShape]]: ...

    def poses(self) -> dict[str, np.ndarray]: ...

    def joints(self) -> dict[str, float]: ...


# ------------------------------------------------------------------- metadata

@dataclass(frozen=True)
class RolloutMetadata:
    """What a rollout was: stored as the "rollout" metadata record.

    Attributes:
        method: "kinematic", "policy" or "demodiffusion".
        noise_level: k = s*/S in [0, 1].
        seed: seed of the policy's noise.
        task: sim task name.
        demo_id: the demo's id in the store.
        policy_hash: sha256 of the policy checkpoint ("" when no policy ran).
        code_version: `version.code_version()` of the code that ran.
        horizon, open_loop: the executor's H and actions per re-plan.
        extra: further (key, value) strings, for example the robot or the scene seed.
    """

    method: str
    noise_level: float
    seed: int
    task: str
    demo_id: str
    policy_hash: str = ""
    code_version: str = ""
    horizon: int = 10
    open_loop: int = 8
    extra: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValidationError(f"method: {self.method!r}, expected one of {', '.join(METHODS)}")
        object.__setattr__(self, "noise_level", check_unit_interval("noise_level", self.noise_level))
        object.__setattr__(self, "extra", tuple((str(k), str(v)) for k, v in self.extra))
        if not self.code_version:
            from demodiffusion_core.version import code_version

            object.__setattr__(self, "code_version", code_version())

    @classmethod
    def for_run(cls, config: ExecutorConfig, *, task: str, demo_id: str, checkpoint: str | os.PathLike | None = None,
                extra: dict[str, Any] | None = None) -> "RolloutMetadata":
        """The metadata of running `config`; `checkpoint` is hashed (sha256) when given."""
        policy_hash = ""
        if checkpoint is not None:
            from demodiffusion_core.policy.checkpoint import file_hash

            policy_hash = file_hash(checkpoint)
        return cls(config.method, config.noise_level, config.seed, task, demo_id, policy_hash,
                   horizon=config.horizon, open_loop=config.open_loop,
                   extra=tuple((k, str(v)) for k, v in (extra or {}).items()))

    def to_record(self) -> dict[str, str]:
        out = {f.name: str(getattr(self, f.name)) for f in fields(self) if f.name != "extra"}
        out["noise_level"] = repr(float(self.noise_level))
        out.update({f"extra.{k}": v for k, v in self.extra})
        return out

    @classmethod
    def from_record(cls, record: dict[str, str]) -> "RolloutMetadata":
        try:
            return cls(record["method"], float(record["noise_level"]), int(record["seed"]), record["task"],
                       record["demo_id"], record.get("policy_hash", ""), record.get("code_version", "") or "unknown",
                       int(record.get("horizon", 10)), int(record.get("open_loop", 8)),
                       tuple((k[len("extra."):], v) for k, v in record.items() if k.startswith("extra.")))
        except (KeyError, ValueError) as exc:
            raise McapLogError(f"rollout metadata: malformed ({exc!r}); expected the fields of RolloutMetadata") from exc


# ---------------------------------------------------------------- kinematics

def link_poses(model: PandaModel, q: np.ndarray, gripper_opening: float) -> dict[str, np.ndarray]:
    """(4, 4) pose in the robot base frame of every Panda link (pinocchio body frames),
    the fingers placed at `gripper_opening` (in [0, 1]) of their travel."""
    pin.framesForwardKinematics(model.model, model.data, np.asarray(q, dtype=np.float64))
    poses = {f.name: model.data.oMf[i].homogeneous.copy() for i, f in enumerate(model.model.frames)
             if f.type == pin.FrameType.BODY}
    hand = poses.get("panda_hand")
    if hand is not None:
        travel = FINGER_TRAVEL * float(np.clip(gripper_opening, 0.0, 1.0))
        for name, sign in (("panda_leftfinger", 1.0), ("panda_rightfinger", -1.0)):
            if name in poses:
                poses[name][:3, 3] += sign * travel * hand[:3, 1]
    return poses


def _quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(np.asarray(rotation, dtype=np.float64))
    return np.array([q.w, q.x, q.y, q.z])


def _chunk_tcp_path(model: PandaModel, q_start: np.ndarray, chunk: np.ndarray) -> np.ndarray:
    """(H + 1, 3) TCP positions a perfect robot would pass through executing `chunk`."""
    actions = np.array(chunk, dtype=np.float64)
    actions[:, 7] = np.clip(actions[:, 7], 0.0, 1.0)  # only the joint velocities matter here
    return model.fk(integrate(q_start, ActionChunk(actions, DROID_RATE_HZ)))[:, :3, 3]


def _line(points: np.ndarray, rgba: tuple[float, float, float, float], thickness: float = 0.005) -> dict:
    return {"type": 0, "pose": {"position": vector3((0, 0, 0)), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
            "thickness": thickness, "scale_invariant": False, "points": points3(points),
            "color": color(*rgba), "colors": [], "indices": []}


def _pose(T: np.ndarray) -> dict:
    T = np.asarray(T, dtype=np.float64)
    return {"position": vector3(T[:3, 3]), "orientation": quaternion_xyzw(_quat_wxyz(T[:3, :3]))}


def shape_primitive(shape: ObjectShape) -> tuple[str, dict]:
    """(SceneEntity array name, Foxglove primitive) of one object shape, in its body frame.
    A capsule is drawn as its cylinder, an ellipsoid as a scaled sphere, a mesh as triangles."""
    rgba = color(*shape.rgba)
    size = np.asarray(shape.size, dtype=np.float64)
    pose = _pose(shape.pose)
    if shape.kind == "box":
        return "cubes", {"pose": pose, "size": vector3(2 * size), "color": rgba}
    if shape.kind in ("sphere", "ellipsoid"):
        axes = 2 * (size if shape.kind == "ellipsoid" else np.full(3, size[0]))
        return "spheres", {"pose": pose, "size": vector3(axes), "color": rgba}
    if shape.kind in ("cylinder", "capsule"):
        r, half = float(size[0]), float(size[1]) + (float(size[0]) if shape.kind == "capsule" else 0.0)
        return "cylinders", {"pose": pose, "size": vector3((2 * r, 2 * r, 2 * half)), "bottom_scale": 1.0,
                             "top_scale": 1.0, "color": rgba}
    if shape.kind == "mesh" and shape.vertices is not None and shape.faces is not None:
        corners = np.asarray(shape.vertices, dtype=np.float64)[np.asarray(shape.faces).reshape(-1)]
        return "triangles", {"pose": pose, "points": points3(corners), "color": rgba, "colors": [], "indices": []}
    raise ValidationError(f"object shape: kind {shape.kind!r}, expected box, sphere, ellipsoid, cylinder, capsule or mesh")


def _pose_matrix(translation: dict, rotation: dict) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = pin.Quaternion(rotation["w"], rotation["x"], rotation["y"], rotation["z"]).toRotationMatrix()
    T[:3, 3] = [translation["x"], translation["y"], translation["z"]]
    return T


def _sphere(center: np.ndarray, diameter: float, rgba: tuple[float, float, float, float]) -> dict:
    return {"pose": {"position": vector3(center), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
            "size": vector3((diameter, diameter, diameter)), "color": color(*rgba)}


# ---------------------------------------------------------------------- logger

@dataclass(frozen=True)
class ImageSettings:
    """Policy camera views in the log.

    Attributes:
        every: log the views every `every` observations (0: no images); each view costs
            one render (~6 ms for 320 x 240 on a CPU here) plus a JPEG encode (~2 ms).
        width, height: pixels.
        jpeg_quality: 1..100.
        cameras: camera names (default: the scene's policy cameras).
    """

    every: int = 0
    width: int = 320
    height: int = 240
    jpeg_quality: int = 80
    cameras: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.every < 0:
            raise ValidationError(f"image_every: {self.every}, expected >= 0 (0 = no images)")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValidationError(f"jpeg_quality: {self.jpeg_quality}, expected 1..100")
        if self.width < 1 or self.height < 1:
            raise ValidationError(f"image size: {self.width}x{self.height}, expected positive pixels")


class RolloutLogger:
    """Write one rollout's MCAP log while `rollout.execute` runs.

    Usage:
        with RolloutLogger(path, metadata=..., model=PandaModel(), env=env, demo=demo,
                           hand=hand, image_every=5) as logger:
            episode = execute(env, demo, config, policy, solver,
                              on_step=logger.on_step, on_replan=logger.on_replan)
            logger.finish(episode)

    Args:
        path: the .mcap file to create.
        metadata: what the rollout is (the "rollout" metadata record).
        model: the Panda model used for the links' FK (its own instance: not thread-safe).
        env: the environment; needed for images (`env.robot.render`).
        demo: the retargeted demo (its TCP path is drawn on /scene/paths).
        hand: the demo's hand (keypoints drawn on /scene/hand, attached as .npy).
        world: the task objects (`WorldSource`): their frames on /tf, geometry on
            /scene/objects, articulations on /objects/joints.
        image_every, image_size, cameras, jpeg_quality: see `ImageSettings`.
        chunk_size, flush_seconds, fsync: see `McapLogWriter`.
    """

    def __init__(self, path: str | os.PathLike, *, metadata: RolloutMetadata, model: PandaModel | None = None,
                 env: Any = None, demo: RobotDemo | None = None, hand: HandTrajectory | None = None,
                 image_every: int = 0, image_size: tuple[int, int] = (320, 240), cameras: Sequence[str] | None = None,
                 jpeg_quality: int = 80, chunk_size: int = 64 * 1024, flush_seconds: float = 1.0,
                 fsync: bool = False, world: WorldSource | None = None) -> None:
        self.images = ImageSettings(image_every, int(image_size[0]), int(image_size[1]), jpeg_quality,
                                    tuple(cameras) if cameras is not None else None)
        self._render = None
        if self.images.every:
            self._render = getattr(getattr(env, "robot", None), "render", None)
            if self._render is None:
                raise ValidationError("image_every > 0 needs an env whose robot can render (env.robot.render); "
                                      "pass image_every=0 for a robot without cameras")
            if self.images.cameras is None:
                self.images = ImageSettings(image_every, self.images.width, self.images.height, jpeg_quality, POLICY_CAMERAS)
        self.metadata = metadata
        self.model = model or PandaModel()
        self.demo = demo
        self.hand = hand
        self.world = world
        self.path = Path(path)
        self._writer = McapLogWriter(self.path, chunk_size=chunk_size, flush_seconds=flush_seconds, fsync=fsync)
        self._t0_ns = time.time_ns()
        self._sim_t0: float | None = None
        self._wall_t0 = time.perf_counter()
        self._step = 0
        self._last_time = 0.0
        self._pending: deque[np.ndarray] = deque()
        self._executed_path: list[np.ndarray] = []
        self._replans = 0
        self._finished = False
        try:
            self._start()
        except BaseException:
            self._writer.close()
            raise

    # -- setup

    def _start(self) -> None:
        w = self._writer
        for topic, name in JSON_TOPICS:
            w.channel(topic, name, SCHEMAS[name])
        w.channel(TOPIC_TF, "foxglove.FrameTransforms")
        w.channel(TOPIC_PATHS, "foxglove.SceneUpdate")
        if self.hand is not None:
            w.channel(TOPIC_HAND, "foxglove.SceneUpdate")
        for camera in self._cameras():
            w.channel(camera_topic(camera), "foxglove.CompressedImage")
        if self.world is not None:
            w.channel(TOPIC_OBJECTS, "foxglove.SceneUpdate")
            w.channel(TOPIC_OBJECT_JOINTS, "demodiffusion.ObjectJoints", SCHEMAS["demodiffusion.ObjectJoints"])
        w.metadata("rollout", self.metadata.to_record())
        if self.hand is not None:
            buffer = io.BytesIO()
            np.save(buffer, np.asarray(self.hand.keypoints, dtype=np.float64), allow_pickle=False)
            w.attachment("hand_keypoints.npy", "application/x-npy", buffer.getvalue(), self._t0_ns)
        if self.demo is not None:
            demo_path = self.demo.retargeted.tcp_poses[:, :3, 3]
            entity = scene_entity(PATH_DEMO, self._t0_ns, BASE_FRAME, lines=[_line(demo_path, style.unit(style.RETARGETED))],
                                  metadata={"what": "the demo's retargeted TCP path"})
            w.write(TOPIC_PATHS, {"deletions": [], "entities": [entity]}, self._t0_ns)
        if self.world is not None:
            entities = []
            for body, shapes in self.world.shapes().items():
                primitives: dict[str, list[dict]] = {}
                for shape in shapes:
                    kind, primitive = shape_primitive(shape)
                    primitives.setdefault(kind, []).append(primitive)
                entities.append(scene_entity(body, self._t0_ns, OBJECT_FRAME_PREFIX + body, frame_locked=True,
                                             spheres=primitives.pop("spheres", None), metadata={"body": body},
                                             **primitives))
            w.write(TOPIC_OBJECTS, {"deletions": [], "entities": entities}, self._t0_ns)

    # -- hooks

    def _time(self, obs: EnvObservation) -> float:
        sim_time = getattr(obs.robot, "time", None)
        if sim_time is None:  # a robot without a clock: wall time since the logger started
            return time.perf_counter() - self._wall_t0
        if self._sim_t0 is None:
            self._sim_t0 = float(sim_time)
        return float(sim_time) - self._sim_t0

    def _ns(self, seconds: float) -> int:
        return self._t0_ns + max(0, round(seconds * 1e9))

    def on_replan(self, record: ReplanRecord) -> None:
        """Log a re-plan (call it before its actions run: `execute(on_replan=...)`)."""
        if self._pending:
            raise McapLogError(f"re-plan at frame {record.frame} while {len(self._pending)} planned actions were not "
                               "executed; expected on_step after every step")
        self._pending.extend(np.asarray(record.executed, dtype=np.float64))
        self._replans += 1
        t = self._last_time
        ns = self._ns(t)
        self._writer.write(TOPIC_PLAN, {"time": t, "frame": int(record.frame), "plan_seconds": float(record.plan_seconds),
                                        "retargeted": record.retargeted, "refined": record.refined,
                                        "executed": record.executed}, ns)
        q = record.observation.robot.q
        entities = [
            scene_entity(PATH_PLAN_RETARGETED, ns, BASE_FRAME, lines=[_line(_chunk_tcp_path(self.model, q, record.retargeted),
                                                                          style.unit(style.RETARGETED, 0.6))],
                         metadata={"frame": str(record.frame), "what": "TCP path of the retargeted chunk"}),
            scene_entity(PATH_PLAN_REFINED, ns, BASE_FRAME, lines=[_line(_chunk_tcp_path(self.model, q, record.refined),
                                                                        style.unit(style.REFINED))],
                         metadata={"frame": str(record.frame), "what": "TCP path of the refined chunk"}),
            self._executed_entity(ns),
        ]
        self._writer.write(TOPIC_PATHS, {"deletions": [], "entities": entities}, ns)

    def on_step(self, obs: EnvObservation) -> None:
        """Log an observation: after the reset, then after every control step."""
        t = self._time(obs)
        if self._step > 0:
            if not self._pending:
                raise McapLogError("a control step without a planned action: pass on_replan=logger.on_replan to execute")
            self._writer.write(TOPIC_ACTION, {"time": self._last_time, "step": self._step - 1,
                                              "action": self._pending.popleft()}, self._ns(self._last_time))
        ns = self._ns(t)
        r = obs.robot
        tcp = np.asarray(r.tcp_pose, dtype=np.float64)
        self._executed_path.append(tcp[:3, 3].copy())
        self._writer.write(TOPIC_JOINTS, {"time": t, "step": self._step, "q": r.q, "dq": r.dq,
                                          "gripper": float(r.gripper_opening), "tcp_position": tcp[:3, 3],
                                          "tcp_quat_wxyz": _quat_wxyz(tcp[:3, :3])}, ns)
        stamp = timestamp(ns)
        transforms = [{"timestamp": stamp, "parent_frame_id": BASE_FRAME, "child_frame_id": name,
                       "translation": vector3(pose[:3, 3]), "rotation": quaternion_xyzw(_quat_wxyz(pose[:3, :3]))}
                      for name, pose in link_poses(self.model, r.q, r.gripper_opening).items()]
        if self.world is not None:
            transforms += [{"timestamp": stamp, "parent_frame_id": BASE_FRAME, "child_frame_id": OBJECT_FRAME_PREFIX + body,
                            "translation": vector3(pose[:3, 3]), "rotation": quaternion_xyzw(_quat_wxyz(pose[:3, :3]))}
                           for body, pose in self.world.poses().items()]
            self._writer.write(TOPIC_OBJECT_JOINTS, {"time": t, "step": self._step,
                                                     "joints": {k: float(v) for k, v in self.world.joints().items()}}, ns)
        self._writer.write(TOPIC_TF, {"transforms": transforms}, ns)
        if self.hand is not None:
            self._write_hand(min(self._step, len(self.hand.keypoints) - 1), ns)
        if self.images.every and self._step % self.images.every == 0:
            self._write_images(ns)
        self._last_time = t
        self._step += 1

    def _write_hand(self, frame: int, ns: int) -> None:
        kp, valid = self.hand.keypoints[frame], self.hand.valid[frame]
        spheres = [_sphere(kp[j], 0.012, (1.0, 0.8, 0.6, 1.0)) for j in range(NUM_KEYPOINTS) if valid[j]]
        lines = []
        for chain in CHAINS:  # the finger chains, wrist to tip
            pts = [kp[j] for j in chain if valid[j]]
            if len(pts) >= 2:
                lines.append(_line(np.asarray(pts), (0.9, 0.6, 0.4, 1.0), 0.004))
        entity = scene_entity("hand", ns, BASE_FRAME, spheres=spheres, lines=lines, metadata={"frame": str(frame)})
        self._writer.write(TOPIC_HAND, {"deletions": [], "entities": [entity]}, ns)

    def _write_images(self, ns: int) -> None:
        import cv2

        s = self.images
        for camera in self._cameras():
            rgb = self._render(camera, s.width, s.height)
            ok, jpeg = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, s.jpeg_quality])
            if not ok:
                raise McapLogError(f"camera {camera}: JPEG encoding failed for a {rgb.shape} image")
            self._writer.write(camera_topic(camera), {"timestamp": timestamp(ns), "frame_id": f"camera_{camera}",
                                                      "data": jpeg.tobytes(), "format": "jpeg"}, ns)

    def _cameras(self) -> tuple[str, ...]:
        return (self.images.cameras or ()) if self.images.every else ()

    def _executed_entity(self, ns: int) -> dict:
        points = np.asarray(self._executed_path) if self._executed_path else np.zeros((0, 3))
        return scene_entity(PATH_EXECUTED, ns, BASE_FRAME, lines=[_line(points, style.unit(style.EXECUTED))],
                            metadata={"what": "the TCP path executed so far"})

    # -- end

    def finish(self, episode: Episode) -> None:
        """Write the result (/result and the "result" metadata record) and close the file."""
        if self._finished:
            raise McapLogError(f"{self.path}: finish() was already called")
        if self._pending:
            raise McapLogError(f"finish: {len(self._pending)} planned actions were never executed")
        ns = self._ns(self._last_time)
        self._writer.write(TOPIC_PATHS, {"deletions": [], "entities": [self._executed_entity(ns)]}, ns)
        result = {"time": self._last_time, "success": bool(episode.success), "steps": int(episode.steps),
                  "replans": len(episode.replans), "seconds": float(episode.seconds)}
        self._writer.write(TOPIC_RESULT, result, ns)
        if self.world is not None:  # the result marker, above the scene
            text = {"pose": {"position": vector3((0.4, 0.0, 0.75)), "orientation": quaternion_xyzw((1, 0, 0, 0))},
                    "billboard": True, "font_size": 0.06, "scale_invariant": False,
                    "color": color(*((0.1, 0.7, 0.2, 1.0) if episode.success else (0.85, 0.15, 0.1, 1.0))),
                    "text": "success" if episode.success else "failure"}
            marker = scene_entity(RESULT_MARKER, ns, BASE_FRAME, texts=[text],
                                  metadata={"success": str(bool(episode.success)).lower()})
            self._writer.write(TOPIC_OBJECTS, {"deletions": [], "entities": [marker]}, ns)
        self._writer.metadata("result", {k: json.dumps(v) for k, v in result.items()})
        self._finished = True
        self._writer.close()

    def close(self, error: BaseException | None = None) -> None:
        """Close the file (without a result unless `finish` ran); `error` is recorded."""
        if self._finished:
            return
        self._finished = True
        try:
            if error is not None:
                self._writer.metadata("aborted", {"error": f"{type(error).__name__}: {error}", "steps": str(max(0, self._step - 1))})
        finally:
            self._writer.close()

    def __enter__(self) -> "RolloutLogger":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close(exc)


# ---------------------------------------------------------------------- reader

@dataclass(frozen=True, eq=False)
class LoggedPlan:
    """A re-plan read back: demo frame, time (s since reset), chunks (H, 8), (n, 8)."""

    frame: int
    time: float
    plan_seconds: float
    retargeted: np.ndarray
    refined: np.ndarray
    executed: np.ndarray


@dataclass(frozen=True)
class RolloutResult:
    success: bool
    steps: int
    replans: int
    seconds: float


@dataclass(frozen=True, eq=False)
class RolloutLog:
    """A rollout loaded from its MCAP (possibly cut short by a crash).

    Attributes:
        path: the file.
        complete: the file was closed properly (it has its footer).
        metadata: every metadata record, by name (values are strings).
        rollout: the "rollout" record parsed, or None if the file has none.
        times: (N,) seconds since the reset of each /joint_states message.
        q, dq: (N, 7) rad, rad/s.
        gripper_opening: (N,) in [0, 1].
        tcp_positions: (N, 3) metres: the executed TCP path.
        actions: (M, 8) the actions sent; action_times (M,) when.
        plans: the re-plans.
        demo_tcp_path: (T, 3) the demo's retargeted TCP path ((0, 3) if not logged).
        image_counts: camera name -> images logged.
        tf_count: /tf messages.
        hand_keypoints: (T, 21, 3) the attached demo hand, or None.
        object_poses: body -> (N, 4, 4) world pose of each task object at each /tf message.
        object_joints: joint name -> (N,) the objects' articulations.
        object_shapes: body -> its /scene/objects entity (Foxglove primitives in the body frame).
        result: how it ended, or None if the file was cut (or the run aborted).
        aborted: the error text of an aborted run, else None.
    """

    path: Path
    complete: bool
    metadata: dict[str, dict[str, str]]
    rollout: RolloutMetadata | None
    times: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    gripper_opening: np.ndarray
    tcp_positions: np.ndarray
    actions: np.ndarray
    action_times: np.ndarray
    plans: tuple[LoggedPlan, ...]
    demo_tcp_path: np.ndarray
    image_counts: dict[str, int] = field(default_factory=dict)
    tf_count: int = 0
    hand_keypoints: np.ndarray | None = None
    result: RolloutResult | None = None
    aborted: str | None = None
    object_poses: dict[str, np.ndarray] = field(default_factory=dict)
    object_joints: dict[str, np.ndarray] = field(default_factory=dict)
    object_shapes: dict[str, dict] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """Control steps logged (actions sent)."""
        return len(self.actions)

    @property
    def image_count(self) -> int:
        return sum(self.image_counts.values())

    @property
    def joint_positions(self) -> np.ndarray:
        """(N, 9): the 7 arm joints (rad) and the 2 finger joints (m), as in the URDF."""
        fingers = FINGER_TRAVEL * np.clip(self.gripper_opening, 0.0, 1.0)
        return np.column_stack([self.q, fingers, fingers]) if len(self.q) else np.zeros((0, 7 + len(FINGER_JOINTS)))


def _rows(values: list, cols: int) -> np.ndarray:
    """(N, cols) float64 from JSON lists (null -> NaN)."""
    if not values:
        return np.zeros((0, cols))
    return np.array([[math.nan if v is None else v for v in row] for row in values], dtype=np.float64).reshape(-1, cols)


def read_rollout_log(path: str | os.PathLike) -> RolloutLog:
    """Load a rollout from its MCAP, complete or cut short (see `mcap_io.read_mcap`)."""
    contents = read_mcap(path)
    try:
        return _parse_rollout(contents)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, McapLogError):
            raise
        raise McapLogError(f"{contents.path}: not a rollout log as RolloutLogger writes it "
                           f"({type(exc).__name__}: {exc})") from exc


def _parse_rollout(contents: McapContents) -> RolloutLog:
    joints = [m.data for m in contents.on(TOPIC_JOINTS)]
    actions = [m.data for m in contents.on(TOPIC_ACTION)]
    plans = tuple(
        LoggedPlan(int(p["frame"]), float(p["time"]), float(p["plan_seconds"]), _rows(p["retargeted"], 8),
                   _rows(p["refined"], 8), _rows(p["executed"], 8))
        for p in (m.data for m in contents.on(TOPIC_PLAN)))
    demo_path = np.zeros((0, 3))
    for m in contents.on(TOPIC_PATHS):
        for entity in m.data.get("entities", []):
            if entity.get("id") == PATH_DEMO and entity.get("lines"):
                demo_path = _rows([[p["x"], p["y"], p["z"]] for p in entity["lines"][0]["points"]], 3)
    results = contents.on(TOPIC_RESULT)
    result = None
    if results:
        r = results[-1].data
        result = RolloutResult(bool(r["success"]), int(r["steps"]), int(r["replans"]), float(r["seconds"]))
    hand = None
    for attachment in contents.attachments:
        if attachment.name == "hand_keypoints.npy":
            hand = np.load(io.BytesIO(attachment.data), allow_pickle=False)
    image_counts = {topic.split("/")[2]: contents.count(topic) for topic, schema in contents.topics.items()
                    if schema == "foxglove.CompressedImage" and topic.startswith("/camera/")}
    rollout = RolloutMetadata.from_record(contents.metadata["rollout"]) if "rollout" in contents.metadata else None
    object_poses: dict[str, list[np.ndarray]] = {}
    for m in contents.on(TOPIC_TF):
        for tf in m.data["transforms"]:
            child = tf["child_frame_id"]
            if child.startswith(OBJECT_FRAME_PREFIX):
                object_poses.setdefault(child[len(OBJECT_FRAME_PREFIX):], []).append(
                    _pose_matrix(tf["translation"], tf["rotation"]))
    joint_rows = [m.data["joints"] for m in contents.on(TOPIC_OBJECT_JOINTS)]
    object_joints = {name: np.array([row.get(name, math.nan) for row in joint_rows], dtype=np.float64)
                     for name in (joint_rows[0] if joint_rows else {})}
    object_shapes = {e["id"]: e for m in contents.on(TOPIC_OBJECTS) for e in m.data.get("entities", [])
                     if e.get("frame_id", "").startswith(OBJECT_FRAME_PREFIX)}
    return RolloutLog(
        path=contents.path, complete=contents.complete, metadata=contents.metadata, rollout=rollout,
        times=np.array([j["time"] for j in joints], dtype=np.float64),
        q=_rows([j["q"] for j in joints], 7), dq=_rows([j["dq"] for j in joints], 7),
        gripper_opening=np.array([j["gripper"] for j in joints], dtype=np.float64),
        tcp_positions=_rows([j["tcp_position"] for j in joints], 3),
        actions=_rows([a["action"] for a in actions], 8),
        action_times=np.array([a["time"] for a in actions], dtype=np.float64),
        plans=plans, demo_tcp_path=demo_path, image_counts=image_counts, tf_count=contents.count(TOPIC_TF),
        hand_keypoints=hand, result=result, aborted=contents.metadata.get("aborted", {}).get("error"),
        object_poses={body: np.stack(poses) for body, poses in object_poses.items()},
        object_joints=object_joints, object_shapes=object_shapes)
