"""The simulated task's objects as a `logs.rollout_log.WorldSource`: what a rollout log
needs to show the world (every non-robot body's geometry in its own frame, its pose
and the objects' joints at each step), read from the MuJoCo model of a `TaskEnv`.

The log itself never imports the simulator; the service hands it this adapter.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from demodiffusion_core.logs.rollout_log import ObjectShape
from demodiffusion_core.sim.scene import geom_mesh

#: MuJoCo geom type -> ObjectShape kind (planes, the floor, are left out).
_KINDS = {2: "sphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder", 6: "box", 7: "mesh"}


def _pose(position: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    import mujoco

    T = np.eye(4)
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat_wxyz, dtype=np.float64))
    T[:3, :3] = mat.reshape(3, 3)
    T[:3, 3] = position
    return T


class SimWorld:
    """The task objects of a `sim.task.TaskEnv` (its model and live data).

    Args:
        env: the environment (anything with `model` and `data` of MuJoCo).
        robot_prefix: bodies and joints whose names start with this are the robot's.
    """

    def __init__(self, env: Any, robot_prefix: str | None = None) -> None:
        from demodiffusion_core.sim.scene import PANDA_BODY_PREFIX

        self.env = env
        prefix = robot_prefix or PANDA_BODY_PREFIX
        model = env.model
        self._bodies: dict[str, int] = {}
        self._shapes: dict[str, list[ObjectShape]] = {}
        for gid in range(model.ngeom):
            kind = _KINDS.get(int(model.geom_type[gid]))
            bid = int(model.geom_bodyid[gid])
            body = model.body(bid).name or f"body{bid}"
            if kind is None or body.startswith(prefix):
                continue
            vertices = faces = None
            if kind == "mesh":
                vertices, faces = geom_mesh(model, gid)
            self._bodies[body] = bid
            self._shapes.setdefault(body, []).append(ObjectShape(
                kind=kind, size=np.array(model.geom_size[gid], dtype=np.float64),
                pose=_pose(model.geom_pos[gid], model.geom_quat[gid]),
                rgba=tuple(float(c) for c in model.geom_rgba[gid]), vertices=vertices, faces=faces))
        self._joints = {model.joint(j).name: int(model.jnt_qposadr[j]) for j in range(model.njnt)
                        if int(model.jnt_type[j]) in (2, 3) and model.joint(j).name
                        and not model.joint(j).name.startswith(prefix)}  # hinge and slide joints

    def shapes(self) -> dict[str, list[ObjectShape]]:
        return dict(self._shapes)

    def poses(self) -> dict[str, np.ndarray]:
        data = self.env.data
        return {body: _pose(data.xpos[bid], data.xquat[bid]) for body, bid in self._bodies.items()}

    def joints(self) -> dict[str, float]:
        qpos = self.env.data.qpos
        return {name: float(qpos[adr]) for name, adr in self._joints.items()}
