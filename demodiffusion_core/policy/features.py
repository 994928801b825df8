"""The policy's observation vector, built from robot and object state.

Per step (28 values): arm joints q (7, rad), gripper opening (1, 1 = open), TCP
position (3, m), TCP rotation as its first two columns (6; continuous, unlike a
quaternion), object state (11: target position, target quat_wxyz, goal position,
articulation angle). The policy is conditioned on `n_obs_steps` consecutive steps.
"""
from __future__ import annotations

import numpy as np

OBS_DIM = 28


def observation_vector(q: np.ndarray, gripper_opening: np.ndarray, tcp_pose: np.ndarray, object_state: np.ndarray) -> np.ndarray:
    """(..., 28) from q (..., 7), gripper_opening (...,), tcp_pose (..., 4, 4), object_state (..., 11)."""
    q = np.asarray(q, dtype=np.float64)
    tcp = np.asarray(tcp_pose, dtype=np.float64)
    rot6 = tcp[..., :3, :2].swapaxes(-1, -2).reshape(*tcp.shape[:-2], 6)
    return np.concatenate(
        [q, np.asarray(gripper_opening, dtype=np.float64)[..., None], tcp[..., :3, 3], rot6, np.asarray(object_state, dtype=np.float64)],
        axis=-1,
    )


def history(frames: np.ndarray, t: int, n_obs_steps: int) -> np.ndarray:
    """(n_obs_steps, D) observations ending at step t, repeating frame 0 before the start."""
    idx = np.clip(np.arange(t - n_obs_steps + 1, t + 1), 0, None)
    return frames[idx]
