"""The MuJoCo scene: the Panda from the project's one URDF, a table, cameras, objects.

The robot is the example-robot-data Panda URDF (`demodiffusion_core.robot.model`),
imported with `mujoco.MjSpec.from_string` after removing its `<visual>` DAE meshes
(MuJoCo cannot read them); the collision meshes (STL) and finger pads (boxes) are
what the simulator collides and renders. Actuators are added here in code
(DESIGN.md sections 6 and 7).

Frames and units: SI (metres, radians, seconds, kilograms, newtons). The world frame
is the robot base frame (`panda_link0` sits at the origin), z up. The table top is
at `TableConfig.top_z` (0 by default: the robot stands on the table, as in DROID's
setups where the arm is mounted at table height). Quaternions are (w, x, y, z).

Composition. `build_scene_spec(config, additions)` builds the robot, table, lights
and cameras, then calls each addition `f(spec, config)` in turn; an addition adds its
own bodies (a task's objects, distractors, articulated fixtures). `add_free_box` is
the building block for loose rigid objects and `add_test_box` is the 4 cm test cube.
`build_scene` compiles the result to an `mujoco.MjModel`.

Control layout of the compiled model (read by `demodiffusion_core.sim.robot`):
- `ARM_ACTUATORS[i]`: a position actuator on `ARM_JOINTS[i]` (ctrl in radians);
- `FINGER_ACTUATORS[i]`: a position actuator on `FINGER_JOINTS[i]` (ctrl in metres,
  0 = closed, 0.04 = open). The URDF's mimic tag also brings a joint equality
  `panda_finger_joint2 = panda_finger_joint1`; it is kept (stiffened), so the two
  fingers stay symmetric about the hand like the real Franka Hand's coupled fingers.
"""
from __future__ import annotations

import os

# The GL backend is chosen when mujoco is first imported: default to headless EGL.
os.environ.setdefault("MUJOCO_GL", "egl")

import re  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Callable, Sequence  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from demodiffusion_core.robot.model import (  # noqa: E402
    ARM_JOINTS,
    FINGER_JOINTS,
    TCP_FRAME,
    panda_urdf_path,
    robots_share_dir,
)
from demodiffusion_core.robot.interface import POLICY_CAMERAS  # noqa: E402, F401  (re-exported: the scene's policy cameras)

#: Names of the actuators the compiled model carries, in action order.
ARM_ACTUATORS: tuple[str, ...] = tuple(f"{joint}_position" for joint in ARM_JOINTS)
FINGER_ACTUATORS: tuple[str, ...] = tuple(f"{joint}_position" for joint in FINGER_JOINTS)
#: Body names of the robot (all get gravity compensation).
PANDA_BODY_PREFIX = "panda_"
#: Site at the URDF's `panda_hand_tcp` frame (same pose as that body).
TCP_SITE = "tcp"
#: Body of the TCP frame, kept by importing with fusestatic="false".
TCP_BODY = TCP_FRAME
#: Cameras around the workspace that record the human demonstration.
CAPTURE_CAMERAS: tuple[str, ...] = (
    "capture_front_left",
    "capture_front_right",
    "capture_side_left",
    "capture_side_right",
)
TABLE_BODY = "table"
TEST_BOX = "test_box"

SceneAddition = Callable[[mujoco.MjSpec, "SceneConfig"], None]
"""Adds bodies to a scene spec; called as `addition(spec, config)`."""


@dataclass(frozen=True)
class TableConfig:
    """The table: a static box slab whose top face is the work surface.

    Attributes:
        top_z: height of the top surface in the world frame, metres.
        center_xy: (x, y) of the slab centre, metres. The default slab reaches
            behind the robot base, so the robot stands on it.
        size_xy: (length along x, width along y), metres.
        thickness: slab thickness, metres.
        friction: MuJoCo (sliding, torsional, rolling) friction coefficients.
    """

    top_z: float = 0.0
    center_xy: tuple[float, float] = (0.35, 0.0)
    size_xy: tuple[float, float] = (1.3, 1.4)
    thickness: float = 0.05
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)


@dataclass(frozen=True)
class ArmGains:
    """Joint-space position servo of the 7 arm joints (MuJoCo position actuators).

    Force on joint i: clip(kp_i (ctrl_i - q_i) - kv_i dq_i, -effort_i, effort_i) with
    the URDF's effort limits (87 N m for joints 1-4, 12 N m for 5-7).

    Attributes:
        kp: (7,) stiffness, N m / rad.
        kv: (7,) damping, N m s / rad.
        armature: (7,) reflected rotor inertia added to each joint, kg m^2 (the
            URDF has none; it also steadies the light wrist joints).
    """

    kp: tuple[float, ...] = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
    kv: tuple[float, ...] = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0)
    armature: tuple[float, ...] = (0.1,) * 7


@dataclass(frozen=True)
class GripperGains:
    """Position servo and contact model of each finger (prismatic joint in metres,
    0 = closed, 0.04 = open).

    The servo is stiff but force-limited, so once a finger is held back by an object
    by more than force_limit / kp (4 mm by default) it squeezes with `force_limit`
    whatever the object's width, like the Franka Hand's force-controlled grasp.

    The finger geoms carry contact priority 1: in a contact with any other geom
    their friction, condim, solref and solimp are the ones used (rubber pads).

    Attributes:
        kp: stiffness, N / m.
        kv: damping, N s / m.
        force_limit: actuator force bound, N per finger (Franka Hand: 70 N
            continuous grasp force for both fingers).
        armature: added finger inertia, kg (keeps the stiff finger servo stable at
            the physics timestep).
        pad_friction: (sliding, torsional, rolling) friction of the finger geoms.
        pad_solref: (timeconst s, dampratio) of finger contacts: stiffer than
            MuJoCo's default (0.02, 1), so a squeezed object sinks in about 0.5 mm.
        pad_solimp: (dmin, dmax, width m) impedance of finger contacts.
        equality_solref: (timeconst s, dampratio) of the finger coupling equality.
    """

    kp: float = 5000.0
    kv: float = 40.0
    force_limit: float = 20.0
    armature: float = 0.05
    pad_friction: tuple[float, float, float] = (1.5, 0.01, 0.0001)
    pad_solref: tuple[float, float] = (0.01, 1.0)
    pad_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    equality_solref: tuple[float, float] = (0.005, 1.0)


@dataclass(frozen=True)
class SceneConfig:
    """Everything `build_scene_spec` needs.

    Attributes:
        timestep: physics timestep, seconds. 1/450 s gives exactly 30 substeps per
            15 Hz control step.
        integrator: MuJoCo integrator ("implicitfast" is stable with stiff servos).
        cone: friction cone, "elliptic" (with `impratio` > 1 it resists slip well).
        impratio: ratio of frictional to normal constraint impedance.
        contact_condim: contact dimensionality of the robot's fingers and the free
            objects: 4 adds torsional friction, so a pinched object does not spin.
        table: the table.
        arm: arm servo gains.
        gripper: finger servo gains and friction.
        offscreen_size: (width, height) of the offscreen framebuffer, pixels: the
            largest image `SimRobot.render` can produce.
        offscreen_samples: multisample anti-aliasing of offscreen rendering. 0 by
            default: with Mesa's CPU renderer, MuJoCo's default of 4 made a 320x240
            frame about 2.6 times slower (8.3 ms against 3.2 ms here).
        capture_target: (3,) point the capture cameras look at, world frame, metres.
    """

    timestep: float = 1.0 / 450.0
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    impratio: float = 10.0
    contact_condim: int = 4
    table: TableConfig = field(default_factory=TableConfig)
    arm: ArmGains = field(default_factory=ArmGains)
    gripper: GripperGains = field(default_factory=GripperGains)
    offscreen_size: tuple[int, int] = (1280, 960)
    offscreen_samples: int = 0
    capture_target: tuple[float, float, float] = (0.5, 0.0, 0.15)


# --------------------------------------------------------------------------- robot


def panda_mjcf_ready_urdf() -> str:
    """The Panda URDF text, prepared for MuJoCo's URDF importer.

    `<visual>` elements (DAE meshes) are removed, `package://` URIs become absolute
    paths, and a `<mujoco><compiler>` tag keeps mesh paths as written
    (strippath="false") and keeps massless links such as `panda_hand_tcp` as bodies
    (fusestatic="false").
    """
    text = panda_urdf_path().read_text()
    text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.DOTALL)
    text = text.replace("package://", f"{robots_share_dir()}/")
    compiler = '<mujoco><compiler strippath="false" fusestatic="false"/></mujoco>'
    text, count = re.subn(r"(<robot\b[^>]*>)", r"\1" + compiler, text, count=1)
    if count != 1:
        raise RuntimeError(f"{panda_urdf_path()}: no <robot> element found")
    return text


def _panda_bodies(spec: mujoco.MjSpec) -> list[mujoco.MjsBody]:
    return [b for b in spec.bodies if b.name.startswith(PANDA_BODY_PREFIX)]


def _configure_panda(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    """Gravity compensation, joint armature, colours, friction and the TCP site."""
    for body in _panda_bodies(spec):
        body.gravcomp = 1.0
    for name, armature in zip(ARM_JOINTS, config.arm.armature):
        spec.joint(name).armature = armature
    for name in FINGER_JOINTS:
        spec.joint(name).armature = config.gripper.armature
    for body in _panda_bodies(spec):
        is_finger = "finger" in body.name
        for geom in body.geoms:
            geom.rgba = [0.15, 0.15, 0.15, 1.0] if is_finger else [0.92, 0.92, 0.92, 1.0]
            if is_finger:
                _make_pad(geom, config)
    spec.body(TCP_BODY).add_site(name=TCP_SITE, size=[0.005, 0.005, 0.005], group=4, rgba=[1, 0, 0, 1])


def _make_pad(geom: mujoco.MjsGeom, config: SceneConfig) -> None:
    """Give a finger geom the rubber-pad contact model (see `GripperGains`)."""
    grip = config.gripper
    geom.priority = 1
    geom.condim = config.contact_condim
    geom.friction = list(grip.pad_friction)
    geom.solref = list(grip.pad_solref)
    geom.solimp = [*grip.pad_solimp, 0.5, 2.0]  # MuJoCo's default midpoint and power


def _configure_finger_equality(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    """Check the URDF mimic equality (joint2 = joint1) and stiffen it."""
    joint_eqs = [e for e in spec.equalities if e.type == mujoco.mjtEq.mjEQ_JOINT]
    pairs = {(e.name1, e.name2) for e in joint_eqs}
    if len(joint_eqs) != 1 or not pairs & {FINGER_JOINTS[::-1], FINGER_JOINTS}:
        raise RuntimeError(
            f"expected one joint equality coupling {FINGER_JOINTS}, found {sorted(pairs)}"
        )
    joint_eqs[0].name = "finger_coupling"
    joint_eqs[0].solref = list(config.gripper.equality_solref)


def _add_actuators(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    """7 arm and 2 finger position actuators, force-limited by the URDF efforts."""
    arm = config.arm
    for joint, name, kp, kv in zip(ARM_JOINTS, ARM_ACTUATORS, arm.kp, arm.kv):
        effort = spec.joint(joint).actfrcrange[1]
        act = spec.add_actuator(name=name, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=kv)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-effort, effort]
    grip = config.gripper
    for joint, name in zip(FINGER_JOINTS, FINGER_ACTUATORS):
        act = spec.add_actuator(name=name, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=grip.kp, kv=grip.kv)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-grip.force_limit, grip.force_limit]


def _configure_options(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    integrators = {"euler": mujoco.mjtIntegrator.mjINT_EULER,
                   "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
                   "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
                   "rk4": mujoco.mjtIntegrator.mjINT_RK4}
    cones = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
    if config.integrator not in integrators:
        raise ValueError(f"integrator: {config.integrator!r}, expected one of {sorted(integrators)}")
    if config.cone not in cones:
        raise ValueError(f"cone: {config.cone!r}, expected one of {sorted(cones)}")
    if not config.timestep > 0:
        raise ValueError(f"timestep: {config.timestep}, expected a positive number of seconds")
    spec.modelname = "demodiffusion_panda_scene"
    spec.option.timestep = config.timestep
    spec.option.integrator = integrators[config.integrator]
    spec.option.cone = cones[config.cone]
    spec.option.impratio = config.impratio
    spec.visual.global_.offwidth = config.offscreen_size[0]
    spec.visual.global_.offheight = config.offscreen_size[1]
    spec.visual.quality.offsamples = config.offscreen_samples
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.4, 0.4, 0.4]


# --------------------------------------------------------------------------- world


def add_table(spec: mujoco.MjSpec, table: TableConfig) -> mujoco.MjsBody:
    """Add the static table slab (top face at `table.top_z`) and a floor 0.75 m below."""
    cx, cy = table.center_xy
    body = spec.worldbody.add_body(name=TABLE_BODY, pos=[cx, cy, table.top_z - table.thickness / 2])
    body.add_geom(
        name="table_top", type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[table.size_xy[0] / 2, table.size_xy[1] / 2, table.thickness / 2],
        rgba=[0.62, 0.48, 0.34, 1.0], friction=list(table.friction),
    )
    spec.worldbody.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3.0, 3.0, 0.1],
        pos=[0.0, 0.0, table.top_z - 0.75], rgba=[0.35, 0.37, 0.4, 1.0],
    )
    return body


def _add_lights(spec: mujoco.MjSpec) -> None:
    for pos in ([0.5, -1.0, 2.0], [0.5, 1.0, 2.0]):
        spec.worldbody.add_light(
            pos=pos, dir=list(-np.asarray(pos) / np.linalg.norm(pos)), castshadow=False,
            diffuse=[0.45, 0.45, 0.45], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        )


def geom_mesh(model: mujoco.MjModel, gid: int) -> tuple[np.ndarray, np.ndarray]:
    """A mesh geom's (V, 3) float64 vertices (its mesh frame, m) and (F, 3) int64 triangles."""
    mid = int(model.geom_dataid[gid])
    v0, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
    f0, nf = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
    return (np.array(model.mesh_vert[v0:v0 + nv], dtype=np.float64),
            np.array(model.mesh_face[f0:f0 + nf], dtype=np.int64))


def look_at_quat(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0, 0, 1)) -> np.ndarray:
    """Orientation (w, x, y, z) of a MuJoCo camera at `eye` looking at `target`.

    A MuJoCo camera looks along its -z axis, with +x to the image right and +y up.

    Args:
        eye, target: (3,) metres.
        up: (3,) direction that should appear upward in the image.
    """
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError(f"look_at_quat: view direction {forward} is parallel to up {up}")
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    rot = np.column_stack([right, cam_up, -forward])
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    return quat


def _add_exterior_camera(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    """DROID-like exterior view: from the robot's left, 0.8 m above the table,
    looking down at the workspace in front of the robot."""
    eye = np.array([0.35, 0.85, config.table.top_z + 0.80])
    target = np.array([0.50, 0.0, config.table.top_z + 0.12])
    spec.worldbody.add_camera(name=POLICY_CAMERAS[0], pos=list(eye), quat=list(look_at_quat(eye, target)), fovy=62.0)


def _add_wrist_camera(spec: mujoco.MjSpec) -> None:
    """DROID-like wrist view, fixed to `panda_hand`: 6 cm off the hand's +x side,
    looking along the approach axis (hand +z), tilted 15 degrees toward the fingers,
    which appear at the bottom of the image."""
    tilt = np.deg2rad(15.0)
    forward = np.array([-np.sin(tilt), 0.0, np.cos(tilt)])  # in the hand frame
    right = np.array([0.0, 1.0, 0.0])
    up = np.cross(right, forward)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([right, up, -forward]).flatten())
    spec.body("panda_hand").add_camera(name=POLICY_CAMERAS[1], pos=[0.06, 0.0, 0.03], quat=list(quat), fovy=80.0)


def _add_capture_cameras(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    """Four cameras on a 1 m circle around `capture_target`, 0.75 m above the table,
    at azimuths +-40 deg (across the table) and +-110 deg (the sides); none behind
    the robot."""
    target = np.asarray(config.capture_target, float)
    for name, azimuth in zip(CAPTURE_CAMERAS, (40.0, -40.0, 110.0, -110.0)):
        a = np.deg2rad(azimuth)
        eye = np.array([target[0] + np.cos(a), target[1] + np.sin(a), config.table.top_z + 0.75])
        spec.worldbody.add_camera(name=name, pos=list(eye), quat=list(look_at_quat(eye, target)), fovy=58.0)


# --------------------------------------------------------------------------- objects


def add_free_box(
    spec: mujoco.MjSpec,
    name: str,
    size: Sequence[float],
    pos: Sequence[float],
    *,
    mass: float,
    quat_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    rgba: Sequence[float] = (0.85, 0.2, 0.2, 1.0),
    friction: Sequence[float] = (1.0, 0.01, 0.0001),
    condim: int = 4,
) -> mujoco.MjsBody:
    """Add a loose rigid box (a body with a free joint) to the world.

    Args:
        spec: the scene being built.
        name: body name; the geom is `{name}_geom`, the free joint `{name}_free`.
        size: (3,) full edge lengths along the body's x, y, z, metres.
        pos: (3,) initial centre in the world frame, metres.
        mass: kilograms.
        quat_wxyz: initial orientation.
        rgba: colour.
        friction: (sliding, torsional, rolling) coefficients; MuJoCo uses the larger
            of the two geoms' values in a contact.
        condim: contact dimensionality (3 sliding only, 4 adds torsional friction).

    Returns:
        The new body, for further additions (sites, child geoms).
    """
    half = np.asarray(size, float) / 2
    if half.shape != (3,) or np.any(half <= 0):
        raise ValueError(f"size: {list(size)}, expected 3 positive edge lengths in metres")
    if not mass > 0:
        raise ValueError(f"mass: {mass}, expected a positive mass in kg")
    body = spec.worldbody.add_body(name=name, pos=list(pos), quat=list(quat_wxyz))
    body.add_freejoint(name=f"{name}_free")
    body.add_geom(
        name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), mass=mass,
        rgba=list(rgba), friction=list(friction), condim=condim,
    )
    return body


def add_test_box(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    """The 4 cm, 50 g test cube, resting on the table at (0.5, 0, top + 0.02)."""
    edge = 0.04
    add_free_box(
        spec, TEST_BOX, (edge, edge, edge), (0.5, 0.0, config.table.top_z + edge / 2),
        mass=0.05, condim=config.contact_condim,
    )


# --------------------------------------------------------------------------- builder


def build_scene_spec(config: SceneConfig | None = None, additions: Sequence[SceneAddition] = ()) -> mujoco.MjSpec:
    """The scene as an editable `MjSpec`: robot, table, lights, cameras, additions.

    Args:
        config: scene parameters (defaults: `SceneConfig()`).
        additions: functions `f(spec, config)` that add bodies (objects, fixtures),
            called in order after the fixed scene is built.
    """
    config = config or SceneConfig()
    spec = mujoco.MjSpec.from_string(panda_mjcf_ready_urdf())
    _configure_options(spec, config)
    _configure_panda(spec, config)
    _configure_finger_equality(spec, config)
    _add_actuators(spec, config)
    add_table(spec, config.table)
    _add_lights(spec)
    _add_exterior_camera(spec, config)
    _add_wrist_camera(spec)
    _add_capture_cameras(spec, config)
    for addition in additions:
        addition(spec, config)
    return spec


def build_scene(config: SceneConfig | None = None, additions: Sequence[SceneAddition] = ()) -> mujoco.MjModel:
    """Compile `build_scene_spec(config, additions)` to an `MjModel`."""
    return build_scene_spec(config, additions).compile()
