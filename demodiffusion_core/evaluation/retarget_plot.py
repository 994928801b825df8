"""A one-page picture of a retargeted demo: TCP path, gripper, IK quality, joints."""
from __future__ import annotations

from demodiffusion_core.evaluation import path_style as style

import os
from pathlib import Path

import numpy as np

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.demo import RobotDemo
from demodiffusion_core.evaluation.plotting import equal_axes_3d
from demodiffusion_core.robot.model import JointLimits
from demodiffusion_core.types import HandTrajectory


def plot_robot_demo(
    demo: RobotDemo, hand: HandTrajectory, limits: JointLimits, path: str | os.PathLike, title: str = ""
) -> Path:
    """Save a 2x2 PNG: 3D wrist and TCP paths (closed frames marked), opening and
    closed flag over time, IK errors, and joints against their limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r, ik = demo.retargeted, demo.ik
    t = r.timestamps
    fig = plt.figure(figsize=(12, 8), dpi=100)
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    wrist = hand.keypoints[:, 0]
    ax.plot(*wrist.T, color="0.6", lw=1, label="human wrist (raw keypoints)")
    ax.plot(*r.tcp_poses[:, :3, 3].T, ":", color=style.unit(style.RETARGETED), lw=2, label="retargeted TCP")
    if r.closed.any():
        ax.scatter(*r.tcp_poses[r.closed, :3, 3].T, color=style.unit(style.RETARGETED_CLOSED), s=8,
                   label="gripper closed")
    if (~ik.reachable).any():
        ax.scatter(*r.tcp_poses[~ik.reachable, :3, 3].T, marker="x", color="k", s=30, label="unreachable")
    ax.set_xlabel("x (m)"), ax.set_ylabel("y (m)"), ax.set_zlabel("z (m)")
    equal_axes_3d(ax, r.tcp_poses[:, :3, 3])
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("paths in the robot base frame")

    ax = fig.add_subplot(2, 2, 2)
    ax.plot(t, r.opening, label="normalized opening")
    ax.axhline(r.params.close_threshold, color="C3", ls="--", lw=1, label="closing threshold")
    ax.fill_between(t, 0, 1, where=r.closed, color="C3", alpha=0.15, label="closed")
    if r.degenerate.any():
        ax.scatter(t[r.degenerate], r.opening[r.degenerate], marker="x", color="k", label="degenerate (interpolated)")
    ax.set_ylim(0, 1.05), ax.set_xlabel("time (s)"), ax.legend(fontsize=8), ax.set_title("gripper")

    ax = fig.add_subplot(2, 2, 3)
    ax.semilogy(t, np.maximum(ik.position_error * 1e3, 1e-6), label="position error (mm)")
    ax.semilogy(t, np.maximum(np.degrees(ik.rotation_error), 1e-6), label="rotation error (deg)")
    ax.set_xlabel("time (s)"), ax.legend(fontsize=8), ax.set_title("IK error per frame")

    ax = fig.add_subplot(2, 2, 4)
    lower, upper = limits.lower, limits.upper
    for j in range(7):
        ax.plot(t, (ik.joints.q[:, j] - lower[j]) / (upper[j] - lower[j]), color=f"C{j}", lw=1, label=f"joint {j + 1}")
    ax.axhspan(0, 0.02, color="k", alpha=0.1), ax.axhspan(0.98, 1, color="k", alpha=0.1)
    ax.set_ylim(0, 1), ax.set_xlabel("time (s)"), ax.set_ylabel("fraction of joint range")
    ax.legend(fontsize=7, ncol=2), ax.set_title("arm joints within their limits")
    fig.suptitle(title or "retargeted demonstration")
    fig.tight_layout()
    out = atomic_write(path, lambda f: fig.savefig(f, format="png"))
    plt.close(fig)
    return out
