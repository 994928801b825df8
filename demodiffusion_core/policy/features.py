"""The policy's observation vector, built from robot and object state.

Per step (28 values): arm joints q (7, rad), gripper opening (1, 1 = open), TCP
position (3, m), TCP rotation as its first two columns (6; continuous, unlike a
quaternion), object state (11: target position, target quat_wxyz, goal position,
articulation angle). The policy is conditioned on `n_obs_steps` consecutive steps.

That vector is the contract between a robot and a policy (the executor, the preview, the
openpi protocol and LeRobot exports all carry it). What a network is fed is derived from
it by `network_features`, by the name in `PolicyConfig.obs_features`:

- "absolute": the 28 values as they are (every checkpoint written before the field);
- "relative": the 28 values, then the target's and the goal's positions relative to the
  TCP, in the TCP's own frame (R_tcp^T (p - p_tcp), 3 + 3 values, m): 34 values. Where a
  thing is from the gripper, in the gripper's frame, is the same for a lid at any place on
  the table, which absolute world coordinates of an unseen object are not.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.errors import ValidationError

OBS_DIM = 28

#: Values per step the network is fed, by `PolicyConfig.obs_features`.
NETWORK_OBS_DIMS: dict[str, int] = {"absolute": OBS_DIM, "relative": OBS_DIM + 6}

#: Column ranges of the observation vector (see the module docstring).
_TCP_POSITION = slice(8, 11)
_TCP_ROT6 = slice(11, 17)
_TARGET_POSITION = slice(17, 20)
_GOAL_POSITION = slice(24, 27)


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


def network_features(obs: np.ndarray, kind: str) -> np.ndarray:
    """(..., NETWORK_OBS_DIMS[kind]) network input from (..., 28) observation vectors.

    Args:
        obs: (..., 28) `observation_vector` rows.
        kind: "absolute" (returned as given) or "relative" (see the module docstring).
    """
    obs = np.asarray(obs, dtype=np.float64)
    if kind == "absolute":
        return obs
    if kind != "relative":
        raise ValidationError(f"obs_features: {kind!r}, expected one of {', '.join(NETWORK_OBS_DIMS)}")
    x_axis, y_axis = obs[..., _TCP_ROT6][..., :3], obs[..., _TCP_ROT6][..., 3:]
    rotation = np.stack([x_axis, y_axis, np.cross(x_axis, y_axis)], axis=-1)  # (..., 3, 3), columns = TCP axes
    tcp = obs[..., _TCP_POSITION]

    def in_tcp_frame(p: np.ndarray) -> np.ndarray:
        return np.einsum("...ji,...j->...i", rotation, p - tcp)

    return np.concatenate([obs, in_tcp_frame(obs[..., _TARGET_POSITION]), in_tcp_frame(obs[..., _GOAL_POSITION])], axis=-1)
