"""Replaying a recorded episode in its scene, for what its recording lacks (`export lerobot`).

The simulation is deterministic: an episode's scene (task + layout) reset to its first
joints and driven by its executed actions goes through the same states. The replay
gives the object state (observation.environment_state) and the policy cameras' frames
at every step, each taken before that step's action, as the observations were. It is
checked at every step against what was recorded (the joints, and the objects' poses
where the recording has them): a replay that leaves the recording (another code
version, another scene) is refused rather than exported with wrong data.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demodiffusion_core.errors import DemoDiffusionError

#: Policy cameras rendered for episodes without frames, and their size (the logs' size).
RENDER_SIZE = (320, 240)
#: Largest joint difference (rad) between a replay and the recording.
JOINT_TOLERANCE = 1e-9
#: Largest object pose difference (m, and rotation matrix entries) against a log's /tf.
POSE_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class Replay:
    """What a replay saw, N steps.

    Attributes:
        object_state: (N, 11) the task's object state before each action.
        prompt: the task's instruction (what the policy was conditioned on).
        images: camera -> (N, H, W, 3) uint8 frames (empty unless asked for).
    """

    object_state: np.ndarray
    prompt: str
    images: dict[str, np.ndarray]


def replay(task, layout: dict, q: np.ndarray, actions: np.ndarray, name: str, *, render: bool,
           object_poses: dict[str, np.ndarray] | None = None) -> Replay:
    """Replay `actions` (N, 8) from `q[0]` in `task`'s scene of `layout`.

    Args:
        task: a `Task` (sim/tasks). layout: its `layout_to_dict` form.
        q: (>= N, 7) recorded joints; q[t] is checked before action t.
        name: the episode's name, for errors.
        render: also render the policy cameras at RENDER_SIZE.
        object_poses: body -> (>= N, 4, 4) recorded object poses to check (a rollout log's /tf).

    Raises:
        DemoDiffusionError: the replay left the recording (which step, by how much).
    """
    from demodiffusion_core.sim.scene import POLICY_CAMERAS
    from demodiffusion_core.sim.task import TaskEnv, layout_from_dict
    from server.world_source import SimWorld

    env = TaskEnv(task, layout_from_dict(layout))
    cameras = POLICY_CAMERAS if render else ()
    frames: dict[str, list] = {cam: [] for cam in cameras}
    states = []
    try:
        world = SimWorld(env) if object_poses else None
        obs = env.reset(q[0])
        for t, action in enumerate(actions):
            drift = float(np.max(np.abs(obs.robot.q - q[t])))
            if drift > JOINT_TOLERANCE:
                raise DemoDiffusionError(f"replaying {name} left the recording at step {t} (joints off by {drift:.2e} "
                                         "rad): made by another code version or in another scene; cannot export it")
            if world is not None:
                seen = world.poses()
                for body, poses in object_poses.items():
                    off = float(np.max(np.abs(seen[body] - poses[t]))) if body in seen else np.inf
                    if off > POSE_TOLERANCE:
                        raise DemoDiffusionError(f"replaying {name}: object {body!r} is {off:.2e} off its logged pose at "
                                                 f"step {t}: the scene differs from the one it ran in; cannot export it")
            states.append(np.asarray(obs.object_state, dtype=np.float64))
            for cam in cameras:
                frames[cam].append(env.robot.render(cam, *RENDER_SIZE))
            obs = env.step(action)
        prompt = obs.prompt
    finally:
        env.close()
    return Replay(np.stack(states) if states else np.zeros((0, 11)), prompt,
                  {cam: np.stack(f) for cam, f in frames.items()})
