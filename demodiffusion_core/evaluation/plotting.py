"""Small helpers shared by the plots."""
from __future__ import annotations

import numpy as np


def equal_axes_3d(ax, points: np.ndarray, min_half: float = 0.05) -> None:
    """Give a 3D axis the same metres per unit on x, y and z around (N, 3) points."""
    pts = np.asarray(points)[np.all(np.isfinite(points), axis=1)]
    center = (pts.max(axis=0) + pts.min(axis=0)) / 2
    half = max(float((pts.max(axis=0) - pts.min(axis=0)).max()) / 2, min_half)
    ax.set_xlim(center[0] - half, center[0] + half)
    ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_zlim(center[2] - half, center[2] + half)
