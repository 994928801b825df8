"""Rollouts drawn as TCP paths: the retargeted demo (dotted), the refined chunks
(solid, what the policy planned at each re-plan) and the executed path."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.demo import RobotDemo
from demodiffusion_core.evaluation import path_style as style
from demodiffusion_core.evaluation.plotting import equal_axes_3d
from demodiffusion_core.robot.actions import integrate
from demodiffusion_core.robot.model import PandaModel
from demodiffusion_core.rollout import Episode
from demodiffusion_core.types import ActionChunk


def planned_tcp_paths(episode: Episode, model: PandaModel) -> list[np.ndarray]:
    """(H + 1, 3) TCP positions each refined chunk would reach from its observed joints."""
    paths = []
    for r in episode.replans:
        q = integrate(np.asarray(r.observation.robot.q), ActionChunk(r.refined, 15.0))
        paths.append(model.fk(q)[:, :3, 3])
    return paths


def plot_rollouts(
    demo: RobotDemo, episodes: Sequence[tuple[str, Episode]], path: str | os.PathLike, title: str = ""
) -> Path:
    """One 3D panel per episode (label, episode): retargeted, refined, executed TCP paths;
    gripper-closed demo frames marked; the outcome in the panel title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = PandaModel()
    target = demo.retargeted.tcp_poses[:, :3, 3]
    fig = plt.figure(figsize=(5 * len(episodes), 5), dpi=100)
    for i, (label, ep) in enumerate(episodes):
        ax = fig.add_subplot(1, len(episodes), i + 1, projection="3d")
        ax.plot(*target.T, ":", color=style.unit(style.RETARGETED), lw=2, label="retargeted (demo)")
        closed = demo.retargeted.closed
        if closed.any():
            ax.scatter(*target[closed].T, color=style.unit(style.RETARGETED_CLOSED), s=10,
                       label="retargeted, gripper closed")
        for j, planned in enumerate(planned_tcp_paths(ep, model)):
            ax.plot(*planned.T, "-", color=style.unit(style.REFINED), lw=1, alpha=0.7,
                    label="refined chunks" if j == 0 else None)
        ax.plot(*ep.tcp_path.T, "-", color=style.unit(style.EXECUTED), lw=1.5, label="executed")
        outcome = "success" if ep.success else "failure"
        ax.set_title(f"{label}: {outcome}")
        ax.set_xlabel("x (m)"), ax.set_ylabel("y (m)"), ax.set_zlabel("z (m)")
        equal_axes_3d(ax, np.concatenate([target, ep.tcp_path]))
        if i == 0:
            ax.legend(loc="upper left", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    out = atomic_write(path, lambda f: fig.savefig(f, format="png"))
    plt.close(fig)
    return out
