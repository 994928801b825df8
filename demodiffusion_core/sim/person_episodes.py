"""Robot episodes that do a task the way a person does: the person-like human, retargeted.

`run_person_episode` draws a scene the way `sim.episodes.run_expert_episode` does (same
stream, same layout for a seed), has the synthetic person-like human
(`sim.human.synthesize_demo`, `docs/human-model.md`) do the task in that scene, retargets
the captured hand with the human's tool offset and executes it kinematically through
the one executor (k = 0, H = 10, 8 actions per re-plan, as `eval` runs kinematic
retargeting). The episode's observations and the actions the executor sent are recorded
in the expert-episode format, so `sim dataset --demonstrator person` writes a dataset of
the person's strategies at the robot level: the role people teleoperating robots play in
a dataset like DROID. The ablation prior of docs/protocol.md's amendment 3 is trained on
it.

Randomness: the layout is the first child of the episode's seed sequence (as for the
expert), the person demo the fourth (the second and third draw the expert's noise and
start posture).
"""
from __future__ import annotations

import time

import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.episodes import ExpertEpisode, episode_layout, episode_seed_sequence, observation_arrays
from demodiffusion_core.sim.task import Task


def run_person_episode(task: Task, seed: int, *, spread: float = 1.0, distractors: int = 2,
                       stream: str = "eval", solver=None) -> ExpertEpisode:
    """One person-strategy episode of `task` in the layout of `(task, stream, seed)`.

    Args:
        task: a paper task (one with a person strategy in `sim.human_strategies`).
        seed: non-negative episode seed.
        spread, distractors: scene randomization, as for the expert.
        stream: random stream.
        solver: IK solver to reuse.

    Returns:
        The episode: observations before each action, the executed actions as labels
        (`actions` = `executed_actions`), and the task's success check at the end.

    Raises:
        ValidationError: the task has no person strategy.
    """
    from demodiffusion_core.demo import retarget_to_robot
    from demodiffusion_core.robot.ik import IKSolver
    from demodiffusion_core.rollout import ExecutorConfig, execute
    from demodiffusion_core.sim.human import HumanDemoParams, retarget_tool_offset, synthesize_demo
    from demodiffusion_core.sim.human_strategies import strategy_for
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.types import RetargetParams

    if strategy_for(task) is None:
        raise ValidationError(f"task {task.name!r}: no person strategy, expected a paper task or a skill-family variant "
                              "(sim/human_strategies.py)")
    start = time.perf_counter()
    layout = episode_layout(task, seed, stream=stream, spread=spread, distractors=int(distractors))
    person_seq = episode_seed_sequence(task.name, seed, stream).spawn(4)[3]
    params = HumanDemoParams()
    human = synthesize_demo(task, params, np.random.default_rng(person_seq), layout)
    solver = solver or IKSolver()
    demo = retarget_to_robot(human.hand, RetargetParams(tool_offset=tuple(retarget_tool_offset(params))), solver)
    observations, sent = [], []
    env = TaskEnv(task, layout)
    try:
        episode = execute(env, demo, ExecutorConfig(method="kinematic"), solver=solver,
                          on_step=observations.append,
                          on_replan=lambda record: sent.extend(record.executed))
        success = episode.success
    finally:
        env.close()
    obs = observations[: len(sent)]  # the observation before each action
    actions = np.asarray(sent, dtype=np.float64).reshape(-1, 8)
    return ExpertEpisode(
        task_name=task.name, prompt=task.prompt, seed=int(seed), stream=stream, spread=float(spread),
        distractors=int(distractors), action_noise_std=0.0, layout=layout, success=bool(success),
        **observation_arrays(obs), actions=actions, executed_actions=actions.copy(), rate_hz=float(demo.retargeted.rate_hz),
        seconds=time.perf_counter() - start,
    )
