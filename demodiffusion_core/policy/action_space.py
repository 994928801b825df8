"""The chunk representation the policy models internally: joint velocities or positions.

The policy's public chunks (sample/refine in and out, the executor, preview and
logs) are always DROID actions: 7 joint velocities (rad/s) and the gripper closing
in [0, 1], one action per control period dt = 1 / DROID_RATE_HZ. With
`action_representation = "position"` the network instead models each chunk as the
joint displacements from the configuration at the chunk's start,

    p_i = dt * sum_{j <= i} v_j,            i = 0 .. H-1  (rad),

the gripper column unchanged. The inverse differences them, v_i = (p_i - p_{i-1}) / dt
with p_{-1} = 0. A velocity chunk integrates its own errors over the chunk; in the
position representation an error in p_i is the error of the configuration reached
after i + 1 steps, whatever the errors before it.
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.actions import DROID_RATE_HZ

ActionRepresentation = Literal["velocity", "position"]
REPRESENTATIONS: tuple[str, ...] = ("velocity", "position")  # the keys of _CONVERSIONS
#: Control period of a DROID action chunk, s.
CONTROL_DT = 1.0 / DROID_RATE_HZ
#: Joint columns of a DROID action (the eighth is the gripper).
JOINTS = 7


def _check(chunks: np.ndarray, name: str) -> np.ndarray:
    chunks = np.asarray(chunks, dtype=np.float64)
    if chunks.ndim < 2 or chunks.shape[-1] != JOINTS + 1:
        raise ValidationError(f"{name}: shape {chunks.shape}, expected (..., H, {JOINTS + 1}) action chunks")
    return chunks


def velocities_to_positions(chunks: np.ndarray, dt: float = CONTROL_DT) -> np.ndarray:
    """Velocity chunks to displacement chunks.

    Args:
        chunks: (..., H, 8) joint velocities (rad/s) and gripper closing [0, 1].
        dt: control period, s.

    Returns:
        (..., H, 8) float64: p_i = dt * sum_{j <= i} v_j (rad, from the chunk's
        starting configuration), gripper column copied.
    """
    chunks = _check(chunks, "velocity chunks")
    out = chunks.copy()
    out[..., :JOINTS] = dt * np.cumsum(chunks[..., :JOINTS], axis=-2)
    return out


def positions_to_velocities(chunks: np.ndarray, dt: float = CONTROL_DT) -> np.ndarray:
    """Displacement chunks back to velocity chunks (the inverse of `velocities_to_positions`).

    Args:
        chunks: (..., H, 8) joint displacements from the chunk's start (rad) and
            gripper closing [0, 1].
        dt: control period, s.

    Returns:
        (..., H, 8) float64: v_i = (p_i - p_{i-1}) / dt (rad/s) with p_{-1} = 0,
        gripper column copied.
    """
    chunks = _check(chunks, "position chunks")
    out = chunks.copy()
    p = chunks[..., :JOINTS]
    out[..., :JOINTS] = np.diff(p, axis=-2, prepend=np.zeros_like(p[..., :1, :])) / dt
    return out


def _velocities(chunks: np.ndarray) -> np.ndarray:
    return _check(chunks, "velocity chunks").copy()


#: representation -> (velocity chunk to it, it back to a velocity chunk).
_CONVERSIONS = {"velocity": (_velocities, _velocities), "position": (velocities_to_positions, positions_to_velocities)}


def _conversion(representation: str) -> tuple:
    try:
        return _CONVERSIONS[representation]
    except KeyError:
        raise ValidationError(f"action_representation: {representation!r}, "
                              f"expected one of {', '.join(REPRESENTATIONS)}") from None


def to_model_space(chunks: np.ndarray, representation: str) -> np.ndarray:
    """(..., H, 8) velocity chunks in the representation the network models."""
    return _conversion(representation)[0](chunks)


def from_model_space(chunks: np.ndarray, representation: str) -> np.ndarray:
    """(..., H, 8) chunks of the network's representation back to velocity chunks."""
    return _conversion(representation)[1](chunks)
