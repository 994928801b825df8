"""Open-loop replay of a retargeted human demo: the paper's "kinematic retargeting".

`replay_open_loop` is the k = 0 method of DESIGN.md section 2 run on the simulator,
with nothing learned in the loop:

1. `retarget_to_robot(hand, params)`: TCP poses, gripper closings and the IK of every
   frame. The tool offset in `params` should be the human's grasp point in the hand
   frame (`sim.human.retarget_tool_offset`), so that the TCP lands where the human's
   fingers grasp; with the paper's zero offset the TCP sits at the wrist, about 12 cm
   behind the fingers.
2. `TaskEnv(task, layout).reset(q[0])`: the arm starts at the IK of the first
   retargeted pose, the gripper open.
3. The shared closed-loop executor (`demodiffusion_core.rollout.execute`) with the
   kinematic method and H = 1, open-loop 1: for t = 0 .. T-2 (T demo frames, so T-1
   control steps of 1/15 s: the episode lasts as long as the demo) the action is
   `chunk_from_state(solver, q_now, poses[t+1:t+2], closing[t+1:t+2])` (the robot
   tracks the demo from where it really is, velocity-limited), the gripper binarized
   (closed where closing >= 0.5) when `gripper_binary`, and the env steps once.
4. The task's success check at the end (no extra settling steps).

Every step records the TCP position error (metres) between the robot's TCP after the
step and the retargeted target it was sent toward (poses[t+1]); the executed TCP path
and the object state over time are kept, so a failure can be explained from the
final state (missed grasp, object dropped, pushed past the goal, ...).

`replay_report` runs that for tasks and seeds from synthetic human demos
(`sim.human.synthesize_demo`, seeded from the "human" stream of
`sim.episodes.episode_seed_sequence`), in the demo's nominal scene or, with
`placement_spread > 0`, in a layout drawn around it from the "eval" stream (spread 1 =
the task's evaluation region, +-5 cm for most objects; no distractors).

Units: metres, radians, seconds; world = robot base frame.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from demodiffusion_core.demo import RobotDemo, retarget_to_robot
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.rollout import GRIPPER, GRIPPER_CLOSE_AT, ExecutorConfig, execute
from demodiffusion_core.sim.task import OBJECT_STATE_DIM, Layout, Task, TaskEnv, layout_to_dict
from demodiffusion_core.types import HandTrajectory, RetargetParams



@dataclass(frozen=True, eq=False)
class ReplayResult:
    """One open-loop replay.

    N = `steps` control steps (T - 1 for a demo of T frames).

    Attributes:
        task_name: the task.
        success: the task's success check after the last step.
        steps: N.
        tracking_error: (N,) metres, |robot TCP after step t - retargeted target
            poses[t+1]| (position only).
        max_tracking_error_m, median_tracking_error_m: of `tracking_error`.
        start_error_m: |TCP after the reset at q[0] - poses[0]| (the IK's error).
        final_object_state: (OBJECT_STATE_DIM,) `Task.object_state` at the end
            (target position, quat wxyz, goal position, articulation angle).
        object_states: (N + 1, OBJECT_STATE_DIM) from the reset to the end.
        tcp_path: (N + 1, 3) executed TCP positions, the reset first.
        target_path: (N + 1, 3) the retargeted TCP positions the robot was sent to.
        gripper_command: (N,) the executed gripper closing.
        gripper_opening: (N + 1,) measured opening in [0, 1] (1 = open).
        demo_summary: `RobotDemo.summary()` of the retargeting (IK errors,
            degenerate frames, gripper flip).
        layout: the scene it ran in.
    """

    task_name: str
    success: bool
    steps: int
    tracking_error: np.ndarray
    max_tracking_error_m: float
    median_tracking_error_m: float
    start_error_m: float
    final_object_state: np.ndarray
    object_states: np.ndarray
    tcp_path: np.ndarray
    target_path: np.ndarray
    gripper_command: np.ndarray
    gripper_opening: np.ndarray
    demo_summary: dict
    layout: Layout

    def diagnostics(self) -> dict:
        """Object-state figures that name a failure: how far the object moved and
        rose, how far it ended from its goal, the articulation angle, and whether
        the gripper closed on something (opening while closed)."""
        pos = self.object_states[:, :3]
        goal = self.object_states[:, 7:10]
        closed = self.gripper_command >= GRIPPER_CLOSE_AT
        opening_closed = self.gripper_opening[1:][closed]
        return {
            "object_moved_m": float(np.linalg.norm(pos[-1] - pos[0])),
            "object_moved_xy_m": [float(v) for v in pos[-1, :2] - pos[0, :2]],
            "object_max_rise_m": float(np.max(pos[:, 2] - pos[0, 2])),
            "object_final_rise_m": float(pos[-1, 2] - pos[0, 2]),
            "final_goal_distance_xy_m": float(np.linalg.norm(pos[-1, :2] - goal[-1, :2])),
            "articulation_start_deg": float(np.degrees(self.object_states[0, 10])),
            "articulation_final_deg": float(np.degrees(self.object_states[-1, 10])),
            "gripper_closed_steps": int(closed.sum()),
            "min_opening_while_closed": None if not len(opening_closed) else float(opening_closed.min()),
            "final_opening": float(self.gripper_opening[-1]),
        }

    def summary(self) -> dict:
        """JSON-ready: success, steps, tracking errors (mm), final object state and
        the diagnostics."""
        return {
            "task": self.task_name,
            "success": self.success,
            "steps": self.steps,
            "max_tracking_error_mm": 1e3 * self.max_tracking_error_m,
            "median_tracking_error_mm": 1e3 * self.median_tracking_error_m,
            "start_error_mm": 1e3 * self.start_error_m,
            "final_object_state": [float(v) for v in self.final_object_state],
            "diagnostics": self.diagnostics(),
            "retarget": {k: self.demo_summary[k] for k in
                         ("frames", "degenerate_frames", "unreachable_frames", "ik_position_error_mm",
                          "gripper_flipped")},
            "layout": layout_to_dict(self.layout),
        }


def replay_open_loop(
    task: Task,
    hand: HandTrajectory,
    layout: Layout,
    retarget_params: RetargetParams,
    *,
    solver: IKSolver | None = None,
    gripper_binary: bool = True,
    robot_demo: RobotDemo | None = None,
    on_step: Callable[[TaskEnv], None] | None = None,
) -> ReplayResult:
    """Retarget `hand` and replay it open loop in `task` laid out as `layout`.

    Args:
        task: the task (its success check and object state are used).
        hand: the human demonstration.
        layout: the scene to replay in (the demo's own for a nominal replay).
        retarget_params: retargeting parameters; set `tool_offset` to the human's
            grasp point (`sim.human.retarget_tool_offset`).
        solver: IK solver to reuse.
        gripper_binary: send 1.0 (closed) where closing >= 0.5, else 0.0; False sends
            the continuous closing.
        robot_demo: an already retargeted demo of `hand` with `retarget_params`
            (skips retargeting; for callers that also need it).
        on_step: called as `on_step(env)` after the reset and after every step
            (to render the replay, or read task-specific state before the env closes).

    Returns:
        The replay's success, tracking errors, paths and final object state.

    Raises:
        ValidationError: a demo of fewer than 2 frames, or a first pose whose IK lies
            outside the joint limits.
    """
    if hand.num_frames < 2:
        raise ValidationError(f"hand: {hand.num_frames} frame(s), expected at least 2 to replay")
    solver = solver or IKSolver()
    demo = robot_demo if robot_demo is not None else retarget_to_robot(hand, retarget_params, solver)
    poses = demo.retargeted.tcp_poses
    states: list[np.ndarray] = []
    opening: list[float] = []
    env = TaskEnv(task, layout)

    def record(obs) -> None:
        states.append(np.array(obs.object_state))
        opening.append(obs.robot.gripper_opening)
        if on_step is not None:
            on_step(env)

    config = ExecutorConfig(method="kinematic", horizon=1, open_loop=1, binarize_gripper=gripper_binary)
    try:
        episode = execute(env, demo, config, solver=solver, on_step=record)
    finally:
        env.close()
    tcp = episode.tcp_path
    err = np.linalg.norm(tcp[1:] - poses[1 : len(tcp), :3, 3], axis=1)
    commands = np.concatenate([r.executed[:, GRIPPER] for r in episode.replans])
    states_arr = np.asarray(states).reshape(-1, OBJECT_STATE_DIM)
    return ReplayResult(
        task_name=task.name, success=episode.success, steps=len(err), tracking_error=err,
        max_tracking_error_m=float(err.max()), median_tracking_error_m=float(np.median(err)),
        start_error_m=float(np.linalg.norm(tcp[0] - poses[0, :3, 3])),
        final_object_state=states_arr[-1], object_states=states_arr, tcp_path=np.asarray(tcp),
        target_path=np.array(poses[:, :3, 3]), gripper_command=commands,
        gripper_opening=np.asarray(opening), demo_summary=demo.summary(), layout=layout,
    )


def replay_layout(task: Task, seed: int, placement_spread: float) -> Layout:
    """The scene a replay runs in: the nominal one at spread 0, else the "eval"
    stream's layout of `seed` at that spread (no distractors)."""
    if not (np.isfinite(placement_spread) and placement_spread >= 0):
        raise ValidationError(f"placement_spread: {placement_spread!r}, expected a scale >= 0 (0 = nominal scene)")
    if placement_spread == 0:
        return task.nominal_layout()
    from demodiffusion_core.sim.episodes import episode_layout

    return episode_layout(task, seed, stream="eval", spread=placement_spread, distractors=0)


def replay_report(
    task_names: Sequence[str],
    seeds: Sequence[int],
    params=None,
    *,
    placement_spread: float = 0.0,
    retarget_params: RetargetParams | None = None,
    gripper_binary: bool = True,
    solver: IKSolver | None = None,
) -> list[dict]:
    """Synthesize, retarget and replay a human demo per (task, seed); one dict each.

    Args:
        task_names: registered task names.
        seeds: demo seeds ("human" stream; with `placement_spread` > 0 also the
            "eval" layout seed).
        params: `HumanDemoParams` (default `HumanDemoParams().clean()`: perfect
            capture, no jitter).
        placement_spread: 0 replays in the demo's nominal scene; > 0 in a layout
            drawn around it at this spread (1 = the evaluation region).
        retarget_params: base retargeting parameters (default `RetargetParams()`);
            the tool offset is always replaced by `retarget_tool_offset(params)`.
        gripper_binary: as in `replay_open_loop`.
        solver: IK solver to reuse.

    Returns:
        `ReplayResult.summary()` plus "seed", "placement_spread", "tool_offset_m"
        and "true_path_error_mm" (median and max of |robot TCP after step t - the
        path the human's true grasp point followed, frame t+1|: retargeting and
        tracking errors together, capture noise included) for each task and seed,
        tasks outer.
    """
    from demodiffusion_core.sim.episodes import episode_seed_sequence
    from demodiffusion_core.sim.human import HumanDemoParams, retarget_tool_offset, synthesize_demo
    from demodiffusion_core.sim.tasks import make_task

    params = params if params is not None else HumanDemoParams().clean()
    offset = tuple(float(v) for v in retarget_tool_offset(params))
    rparams = dataclasses.replace(retarget_params or RetargetParams(), tool_offset=offset)
    solver = solver or IKSolver()
    tasks = [make_task(name) for name in task_names]
    rows = []
    for task in tasks:
        for seed in seeds:
            rng = np.random.default_rng(episode_seed_sequence(task.name, seed, "human"))
            demo = synthesize_demo(task, params, rng)
            layout = replay_layout(task, seed, placement_spread)
            result = replay_open_loop(task, demo.hand, layout, rparams, solver=solver, gripper_binary=gripper_binary)
            row = result.summary()
            truth = np.linalg.norm(result.tcp_path[1:] - demo.tcp_poses[1 : result.steps + 1, :3, 3], axis=1)
            row.update(seed=int(seed), placement_spread=float(placement_spread), tool_offset_m=list(offset),
                       true_path_error_mm={"median": float(1e3 * np.median(truth)), "max": float(1e3 * truth.max())})
            rows.append(row)
    return rows
