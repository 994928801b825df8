"""How far the synthetic human is from the robot expert, and what that does to
kinematic retargeting: the measurements behind docs/human-model.md.

`compare_to_expert` synthesizes a task's human demo (the evaluation's own: nominal
scene, "human" seed stream, seed 0, default capture model unless told otherwise),
retargets it with one tool offset, and measures the retargeted TCP path against the
robot expert's TCP path in the same scene (the expert plan densified at 60 Hz from
the robot's ready pose): for every retargeted frame the distance to the nearest
point of the expert path (median and max, mm), and the same from the expert's path
after its first keyframe to the retargeted one (its max: a place the expert goes that
the human's TCP never comes near; the expert's transport from the robot's ready pose
is left out, a person's hand starts elsewhere). The two paths have different timings by design, so the comparison is
between paths, not frame by frame.

`kinematic_success` runs the evaluation harness's own episodes (method kinematic,
`evaluation.harness.run_job`: evaluation scenes at spread 1 with 2 distractors from
the "eval" seed stream) for a given retargeted demo.

Units: metres in, millimetres in the reported dicts.
"""
from __future__ import annotations

import numpy as np

from demodiffusion_core.demo import RobotDemo
from demodiffusion_core.retarget.gripper import retarget
from demodiffusion_core.sim.expert import densify
from demodiffusion_core.sim.human import HumanDemo, HumanDemoParams, synthesize_demo
from demodiffusion_core.sim.task import Layout, Task, TaskEnv
from demodiffusion_core.types import RetargetParams

#: The Panda tool offset (`types.PANDA_TOOL_OFFSET`), repeated here only as a default
#: argument; `evaluation_report` does not use it (it takes the harness's own demo).
_PANDA_TOOL_OFFSET = (0.0, 0.0, 0.12)

#: Rate at which the expert's path is densified for the nearest-point distances.
EXPERT_PATH_HZ = 60.0


def expert_tcp_path(task: Task, layout: Layout) -> np.ndarray:
    """(N, 3) the expert's planned TCP positions in `layout`, from the ready pose."""
    env = TaskEnv(task, layout)
    try:
        obs = env.reset()
        start = np.array(obs.robot.tcp_pose)
        plan = task.expert_plan(env)
    finally:
        env.close()
    poses, _ = densify(start, 0.0, plan, EXPERT_PATH_HZ)
    return np.concatenate([start[None, :3, 3], poses[:, :3, 3]])


def expert_task_path(task: Task, layout: Layout) -> np.ndarray:
    """(N, 3) the expert's path from its first keyframe on (without the transport from
    the robot's ready pose, which a person's hand, starting elsewhere, never follows)."""
    env = TaskEnv(task, layout)
    try:
        env.reset()
        plan = task.expert_plan(env)
    finally:
        env.close()
    poses, _ = densify(plan[0].tcp_pose, 0.0, plan[1:], EXPERT_PATH_HZ)
    return np.concatenate([plan[0].tcp_pose[None, :3, 3], poses[:, :3, 3]])


def nearest_distances(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(N,) distance from each of (N, 3) points to the polyline (M, 3) `path`."""
    a, b = path[:-1], path[1:]
    ab = b - a
    denom = np.maximum((ab * ab).sum(axis=1), 1e-18)
    rel = points[:, None, :] - a[None]
    t = np.clip((rel * ab[None]).sum(axis=2) / denom[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2).min(axis=1)


def task_human_demo(task: Task, params: HumanDemoParams | None = None, seed: int = 0) -> HumanDemo:
    """The task's human demo as the evaluation records it (nominal scene, "human" stream)."""
    from demodiffusion_core.sim.episodes import episode_seed_sequence

    rng = np.random.default_rng(episode_seed_sequence(task.name, seed, "human"))
    return synthesize_demo(task, params or HumanDemoParams(), rng)


def compare_to_expert(task: Task, params: HumanDemoParams | None = None, *, seed: int = 0,
                      tool_offset: tuple[float, float, float] = _PANDA_TOOL_OFFSET) -> dict:
    """Retargeted-human TCP path against the expert's TCP path, in the demo's scene.

    Returns:
        {"task", "strategy", "frames", "tool_offset_m", "deviation_mm": {"median", "max"},
         "expert_to_human_max_mm", "contact_deviation_mm" (median over the strategy's
         contact frames, or None), "closed_fraction"}.
    """
    demo = task_human_demo(task, params, seed)
    retargeted, _ = retarget(demo.hand, RetargetParams(tool_offset=tuple(tool_offset)))
    tcp = retargeted.tcp_poses[:, :3, 3]
    expert = expert_tcp_path(task, demo.layout)
    d = nearest_distances(tcp, expert)
    back = nearest_distances(expert_task_path(task, demo.layout), tcp)
    contact = None
    if demo.contact_frames is not None and len(demo.contact_frames):
        frames = np.clip(demo.contact_frames, 0, len(tcp) - 1)
        contact = float(np.median(d[frames]) * 1000)
    return {
        "task": task.name, "strategy": demo.strategy, "frames": demo.num_frames,
        "tool_offset_m": [float(v) for v in tool_offset],
        "deviation_mm": {"median": float(np.median(d) * 1000), "max": float(d.max() * 1000)},
        "expert_to_human_max_mm": float(back.max() * 1000),
        "contact_deviation_mm": contact,
        "closed_fraction": float(np.mean(retargeted.closed)),
    }


def kinematic_success(task_name: str, demo: RobotDemo, episodes: int, base_seed: int = 0) -> list[bool]:
    """Success of the kinematic method on the evaluation's first `episodes` scenes."""
    from demodiffusion_core.evaluation.harness import EvalJob, run_job

    out = []
    for e in range(episodes):
        job = EvalJob(task_name, "kinematic", 0.0, 0, base_seed + e, demo, None, 2, 1.0, 8)
        out.append(bool(run_job(job).success))
    return out


def path_report(task: Task, demo: RobotDemo, layout: Layout) -> dict:
    """The retargeted TCP path of `demo` against the expert's path in `layout`, mm."""
    tcp = np.asarray(demo.retargeted.tcp_poses)[:, :3, 3]
    d = nearest_distances(tcp, expert_tcp_path(task, layout))
    back = nearest_distances(expert_task_path(task, layout), tcp)
    return {"deviation_mm": {"median": float(np.median(d) * 1000), "max": float(d.max() * 1000)},
            "expert_to_human_max_mm": float(back.max() * 1000),
            "closed_fraction": float(np.mean(demo.retargeted.closed))}


def evaluation_report(task: Task, episodes: int = 4, base_seed: int = 0) -> dict:
    """The evaluation's own demo of `task` (`evaluation.harness.task_demo`: whatever
    human and tool offset the code base defines) measured against the expert's path
    in its nominal scene, and the kinematic method's success on the first `episodes`
    evaluation scenes. Written to work on the code before issue 12 too, for the
    before/after figures of docs/human-model.md."""
    from demodiffusion_core.evaluation.harness import task_demo

    demo = task_demo(task.name)
    row = {"task": task.name} | path_report(task, demo, task.nominal_layout())
    wins = kinematic_success(task.name, demo, episodes, base_seed)
    row["kinematic_success"] = [int(w) for w in wins]
    return row
