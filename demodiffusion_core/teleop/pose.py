"""Checking a TCP target pose that arrives from outside (a browser gizmo, a REST client).

A target must be a finite (4, 4) homogeneous matrix in the robot base frame whose
rotation is a proper rotation. Gizmos send float32 quaternions, so the rotation is
accepted within `ORTHONORMAL_TOLERANCE` of orthonormal and then projected onto the
nearest rotation (SVD); anything farther is refused with the error measured.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.errors import ValidationError

#: Largest accepted ||R^T R - I|| (Frobenius) of a target's rotation part.
ORTHONORMAL_TOLERANCE = 1e-3


def check_target_pose(value: object, name: str = "tcp_pose") -> np.ndarray:
    """A (4, 4) float64 pose with an exactly orthonormal rotation, or a ValidationError.

    Raises:
        ValidationError: not (4, 4); NaN or inf; last row not [0, 0, 0, 1]; rotation
            farther than `ORTHONORMAL_TOLERANCE` from orthonormal, or a reflection.
    """
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"{name}: cannot be read as numbers ({exc}); expected a 4x4 matrix") from exc
    if T.shape != (4, 4):
        raise ValidationError(f"{name}: shape {T.shape}, expected (4, 4) (a homogeneous pose, rows first)")
    if not np.all(np.isfinite(T)):
        i, j = (int(k) for k in np.argwhere(~np.isfinite(T))[0])
        raise ValidationError(f"{name}: non-finite value {T[i, j]} at [{i}][{j}], expected finite numbers")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValidationError(f"{name}: last row {T[3].tolist()}, expected [0, 0, 0, 1]")
    R = T[:3, :3]
    err = float(np.linalg.norm(R.T @ R - np.eye(3)))
    det = float(np.linalg.det(R))
    if err > ORTHONORMAL_TOLERANCE or det <= 0:
        raise ValidationError(f"{name}: rotation part is {err:.3g} from orthonormal (det {det:.4f}), expected a proper "
                              f"rotation (||R^T R - I|| <= {ORTHONORMAL_TOLERANCE:g}, det +1)")
    U, _, Vt = np.linalg.svd(R)
    T[:3, :3] = U @ Vt
    return T


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (rad) of the rotation between two (3, 3) rotations."""
    cos = (np.trace(np.asarray(Ra).T @ np.asarray(Rb)) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))
