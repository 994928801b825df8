"""A small adapter from MuJoCo geoms to viser primitives.

`scene_primitives(model, data)` reads every geom of a compiled task scene at its world
pose (after `mj_forward`) and describes it as a `Primitive`; `add_primitives` draws them
with viser's boxes, spheres, cylinders and meshes. The robot's own geoms are skipped
(the studio draws the Panda from its URDF), and so are planes (the floor: viser's grid
stands in for it).

Units: metres; quaternions (w, x, y, z); world = robot base frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import demodiffusion_core.sim  # noqa: F401  (first: it selects headless EGL before mujoco loads)
import mujoco
import numpy as np
import viser

from demodiffusion_core.sim.scene import PANDA_BODY_PREFIX, geom_mesh

_GEOM = mujoco.mjtGeom
#: MuJoCo geom types the adapter draws, by the name used in `Primitive.kind`.
KINDS = {
    int(_GEOM.mjGEOM_BOX): "box",
    int(_GEOM.mjGEOM_SPHERE): "sphere",
    int(_GEOM.mjGEOM_ELLIPSOID): "ellipsoid",
    int(_GEOM.mjGEOM_CYLINDER): "cylinder",
    int(_GEOM.mjGEOM_CAPSULE): "capsule",
    int(_GEOM.mjGEOM_MESH): "mesh",
}


@dataclass(frozen=True, eq=False)
class Primitive:
    """One geom, ready to draw.

    Attributes:
        name: node name (the geom's name, or "geom<id>").
        body: name of the body it belongs to.
        kind: "box", "sphere", "ellipsoid", "cylinder", "capsule" or "mesh".
        size: MuJoCo's (3,) size: half-extents for a box and an ellipsoid, (radius,)
            for a sphere, (radius, half-length) for a cylinder and a capsule.
        position: (3,) world position of the geom frame, metres.
        quat_wxyz: (4,) world orientation of the geom frame.
        rgba: (4,) colour in [0, 1].
        vertices, faces: (V, 3) metres in the geom frame and (F, 3) indices, for meshes.
    """

    name: str
    body: str
    kind: str
    size: np.ndarray
    position: np.ndarray
    quat_wxyz: np.ndarray
    rgba: np.ndarray
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None


def _quat_from_xmat(xmat: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.asarray(xmat, dtype=np.float64).ravel())
    return quat


def scene_primitives(model: mujoco.MjModel, data: mujoco.MjData, *, skip_robot: bool = True) -> list[Primitive]:
    """Every drawable geom of `model` at its pose in `data` (run `mj_forward` first).

    Args:
        model: the compiled scene.
        data: its state.
        skip_robot: leave out geoms of bodies named `panda_*`.
    """
    out = []
    for gid in range(model.ngeom):
        kind = KINDS.get(int(model.geom_type[gid]))
        body = model.body(int(model.geom_bodyid[gid])).name
        if kind is None or (skip_robot and body.startswith(PANDA_BODY_PREFIX)):
            continue
        vertices = faces = None
        if kind == "mesh":
            vertices, faces = geom_mesh(model, gid)
            vertices, faces = vertices.astype(np.float32), faces.astype(np.uint32)
        out.append(Primitive(
            name=model.geom(gid).name or f"geom{gid}",
            body=body,
            kind=kind,
            size=np.array(model.geom_size[gid], dtype=np.float64),
            position=np.array(data.geom_xpos[gid], dtype=np.float64),
            quat_wxyz=_quat_from_xmat(data.geom_xmat[gid]),
            rgba=np.array(model.geom_rgba[gid], dtype=np.float64),
            vertices=vertices,
            faces=faces,
        ))
    return out


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    r, g, b = (int(round(255 * float(np.clip(c, 0, 1)))) for c in rgba[:3])
    return (r, g, b)


def _opacity(rgba: np.ndarray) -> float | None:
    return None if rgba[3] >= 1.0 else float(rgba[3])


def add_primitive(scene: viser.SceneApi, root: str, p: Primitive) -> list[viser.SceneNodeHandle]:
    """Draw one primitive under the node `root`; returns the nodes added."""
    name = f"{root}/{p.name}"
    pose = dict(position=tuple(p.position), wxyz=tuple(p.quat_wxyz))
    look = dict(color=_rgb(p.rgba), opacity=_opacity(p.rgba))
    if p.kind == "box":
        return [scene.add_box(name, dimensions=tuple(2 * p.size), **look, **pose)]
    if p.kind == "sphere":
        return [scene.add_icosphere(name, radius=float(p.size[0]), **look, **pose)]
    if p.kind == "ellipsoid":
        return [scene.add_icosphere(name, radius=1.0, scale=tuple(p.size), **look, **pose)]
    if p.kind == "cylinder":
        return [scene.add_cylinder(name, radius=float(p.size[0]), height=float(2 * p.size[1]), **look, **pose)]
    if p.kind == "capsule":
        # A frame at the geom pose, holding the shaft and the two end caps.
        radius, half = float(p.size[0]), float(p.size[1])
        nodes: list[viser.SceneNodeHandle] = [scene.add_frame(name, show_axes=False, **pose)]
        nodes.append(scene.add_cylinder(f"{name}/shaft", radius=radius, height=2 * half, **look))
        for side, z in (("top", half), ("bottom", -half)):
            nodes.append(scene.add_icosphere(f"{name}/{side}", radius=radius, position=(0.0, 0.0, z), **look))
        return nodes
    if p.kind == "mesh":
        return [scene.add_mesh_simple(name, p.vertices, p.faces, **look, **pose)]
    raise ValueError(f"primitive {p.name}: kind {p.kind!r}, expected one of {sorted(set(KINDS.values()))}")


def add_primitives(scene: viser.SceneApi, root: str, primitives: list[Primitive]) -> list[viser.SceneNodeHandle]:
    """Draw all primitives under `root`; returns every node added."""
    nodes: list[viser.SceneNodeHandle] = []
    for p in primitives:
        nodes.extend(add_primitive(scene, root, p))
    return nodes
