"""Plots of policy training."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

from demodiffusion_core.atomic import atomic_write


def plot_loss_curve(losses: Sequence[tuple[int, float]], path: str | os.PathLike, title: str = "") -> Path:
    """Save the training loss (mean over each logging window) against the step, log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [s for s, _ in losses]
    values = [v for _, v in losses]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    ax.semilogy(steps, values, lw=1.5)
    ax.set_xlabel("training step"), ax.set_ylabel("loss (MSE, normalized units)")
    ax.set_title(title or "training loss"), ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    out = atomic_write(path, lambda f: fig.savefig(f, format="png"))
    plt.close(fig)
    return out
