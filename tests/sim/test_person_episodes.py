"""Person-strategy episodes: the person's retargeted hand, executed, in the expert's scene."""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.dataset import DatasetConfig, family_tasks, plan_jobs
from demodiffusion_core.sim.episodes import run_expert_episode
from demodiffusion_core.sim.person_episodes import run_person_episode
from demodiffusion_core.sim.task import TaskEnv
from demodiffusion_core.sim.tasks import make_task
from tests.sim.toy_task import PickBox


def test_actions_replayed_from_the_start_reproduce_the_episode() -> None:
    task = make_task("close_microwave")
    ep = run_person_episode(task, 2, spread=1.0, distractors=1)
    expert = run_expert_episode(task, 2, spread=1.0, distractors=1)
    assert ep.layout == expert.layout  # the same scene as the expert's episode of that seed
    n = len(ep.actions)
    assert n > 50 and ep.q.shape == (n, 7) and ep.object_state.shape[0] == n
    np.testing.assert_array_equal(ep.actions, ep.executed_actions)
    # Open loop from the recorded start, the recorded actions give the recorded states:
    # the observations are the ones before each action, and the labels what was sent.
    env = TaskEnv(task, ep.layout)
    obs = env.reset(ep.q[0])
    qs = [obs.robot.q.copy()]
    for action in ep.actions[:-1]:
        qs.append(env.step(action).robot.q.copy())
    env.step(ep.actions[-1])
    assert env.success() == ep.success
    env.close()
    np.testing.assert_allclose(np.asarray(qs), ep.q, atol=1e-9)
    # The person's way, not the expert's: it starts where the person's hand starts.
    assert not np.allclose(ep.q[0], expert.q[0], atol=0.05)


def test_person_needs_a_task_with_a_strategy() -> None:
    with pytest.raises(ValidationError, match="task 'pick_box': no person strategy"):
        run_person_episode(PickBox(), 0)
    # The skill family has the person's strategies too (sim/skills/person.py).
    family = DatasetConfig(episodes=3, demonstrator="person")
    assert {j.demonstrator for j in plan_jobs(family, family_tasks(family))} == {"person"}
    with pytest.raises(ValidationError, match="demonstrator: 'robot', expected one of expert, person"):
        DatasetConfig(episodes=2, family="paper", demonstrator="robot")
    config = DatasetConfig(episodes=2, family="paper", tasks=("iron_right",), demonstrator="person")
    assert {j.demonstrator for j in plan_jobs(config, [make_task("iron_right")])} == {"person"}
