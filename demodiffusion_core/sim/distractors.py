"""Distractor objects: loose boxes and cylinders a policy must learn to ignore."""
from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np

from demodiffusion_core.sim.scene import SceneAddition, SceneConfig
from demodiffusion_core.sim.task import Placement

#: (kind, full size in metres, rgba) of the distractor catalogue, picked by index.
CATALOGUE: tuple[tuple[str, tuple[float, float, float], tuple[float, float, float, float]], ...] = (
    ("box", (0.05, 0.05, 0.05), (0.2, 0.4, 0.9, 1.0)),
    ("cylinder", (0.06, 0.06, 0.08), (0.9, 0.8, 0.2, 1.0)),
    ("box", (0.08, 0.04, 0.03), (0.3, 0.8, 0.3, 1.0)),
    ("cylinder", (0.04, 0.04, 0.10), (0.7, 0.3, 0.7, 1.0)),
)


def sample_distractors(
    rng: np.random.Generator,
    count: int,
    avoid: Sequence[tuple[float, float]],
    *,
    clearance: float = 0.15,
    region: tuple[tuple[float, float], tuple[float, float]] = ((0.35, 0.75), (-0.4, 0.4)),
) -> tuple[Placement, ...]:
    """Draw `count` distractor placements at least `clearance` metres (in x, y) from
    every point in `avoid` and from each other, inside `region` ((x range), (y range))."""
    placed: list[Placement] = []
    points = [tuple(p) for p in avoid]
    for i in range(count):
        for _ in range(200):
            xy = rng.uniform([region[0][0], region[1][0]], [region[0][1], region[1][1]])
            if all(np.hypot(*(xy - np.asarray(p))) >= clearance for p in points):
                break
        else:
            raise RuntimeError(f"no room for distractor {i} with {clearance} m clearance")
        kind = int(rng.integers(len(CATALOGUE)))
        height = CATALOGUE[kind][1][2]
        placed.append(Placement(f"distractor_{i}_{kind}", (float(xy[0]), float(xy[1]), height / 2), float(rng.uniform(-np.pi, np.pi))))
        points.append(tuple(xy))
    return tuple(placed)


def _catalogue_index(placement: Placement) -> int:
    return int(placement.name.rsplit("_", 1)[1])


def distractor_additions(placements: Sequence[Placement]) -> list[SceneAddition]:
    """Scene additions for distractor placements made by `sample_distractors`."""

    def add(spec: mujoco.MjSpec, config: SceneConfig, p: Placement) -> None:
        kind, size, rgba = CATALOGUE[_catalogue_index(p)]
        pos = [p.pos[0], p.pos[1], config.table.top_z + p.pos[2]]
        quat = [np.cos(p.yaw / 2), 0.0, 0.0, np.sin(p.yaw / 2)]
        body = spec.worldbody.add_body(name=p.name, pos=pos, quat=quat)
        body.add_freejoint(name=f"{p.name}_free")
        if kind == "box":
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in size], mass=0.1, rgba=list(rgba))
        else:
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[size[0] / 2, size[2] / 2], mass=0.1, rgba=list(rgba))

    return [lambda spec, config, p=p: add(spec, config, p) for p in placements]
