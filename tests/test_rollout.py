"""The closed-loop executor: every method through one loop, on the simulated robot."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from demodiffusion_core.demo import retarget_to_robot
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.model import HOME_Q
from demodiffusion_core.rollout import ExecutorConfig, execute
from demodiffusion_core.sim.task import TaskEnv
from demodiffusion_core.types import RetargetParams
from tests.conftest import clean_human_demo
from tests.policy.conftest import train_tiny_policy


@pytest.fixture(scope="module")
def solver() -> IKSolver:
    return IKSolver()


@pytest.fixture(scope="module")
def bear(solver):
    return clean_human_demo("pick_bear", solver)


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    return train_tiny_policy(tmp_path_factory.mktemp("rollout"))[1]


def test_kinematic_replays_a_clean_demo(bear, solver) -> None:
    task, human, demo = bear
    env = TaskEnv(task, human.layout)
    episode = execute(env, demo, ExecutorConfig(method="kinematic"), solver=solver)
    env.close()
    assert episode.success
    assert episode.steps == demo.retargeted.num_frames - 1  # as long as the demo
    assert all(len(r.executed) <= 8 for r in episode.replans)
    # kinematic: executed = retargeted chunk (gripper binarized)
    r = episode.replans[3]
    np.testing.assert_array_equal(r.refined, r.retargeted)
    np.testing.assert_array_equal(r.executed[:, :7], r.retargeted[: len(r.executed), :7])
    assert set(np.unique(r.executed[:, 7])) <= {0.0, 1.0}
    # the robot starts at the IK of the first retargeted pose
    np.testing.assert_allclose(episode.tcp_path[0], demo.retargeted.tcp_poses[0, :3, 3], atol=5e-3)


def test_open_loop_one_replans_every_step(bear, solver) -> None:
    """open_loop = 1 (the authors' release): one action per re-plan, each re-plan's chunk built
    from where the robot is, and the episode as long as with 8 per re-plan."""
    task, human, demo = bear
    env = TaskEnv(task, human.layout)
    episode = execute(env, demo, ExecutorConfig(method="kinematic", open_loop=1), solver=solver)
    env.close()
    assert episode.steps == demo.retargeted.num_frames - 1
    assert len(episode.replans) == episode.steps
    assert all(r.executed.shape == (1, 8) for r in episode.replans)
    assert [r.frame for r in episode.replans[:4]] == [0, 1, 2, 3]


def test_start_q_overrides_where_the_arm_starts(bear, solver) -> None:
    """Diagnostics (bench.start_states) start the arm elsewhere; the demo still sets the length."""
    task, human, demo = bear
    start = HOME_Q + np.array([0.3, 0.1, 0.0, 0.2, 0.0, -0.2, 0.5])  # away from where this demo starts
    env = TaskEnv(task, human.layout)
    first: list[np.ndarray] = []
    episode = execute(env, demo, ExecutorConfig(method="kinematic"), solver=solver,
                      on_step=lambda obs: first.append(obs.robot.q.copy()) if not first else None, start_q=start)
    env.close()
    np.testing.assert_allclose(first[0], start, atol=1e-9)
    assert not np.allclose(start, demo.ik.joints.q[0], atol=1e-2)
    np.testing.assert_allclose(episode.tcp_path[0], solver.model.fk(start)[:3, 3], atol=1e-6)
    assert episode.steps == demo.retargeted.num_frames - 1


def test_zero_tool_offset_fails_the_pick(bear, solver) -> None:
    """TCP at the human wrist: the fingers close 12 cm short of the bear (the check can fail)."""
    task, human, _ = bear
    demo = retarget_to_robot(human.hand, RetargetParams(), solver)
    env = TaskEnv(task, human.layout)
    assert not execute(env, demo, ExecutorConfig(method="kinematic"), solver=solver).success
    env.close()


@pytest.mark.parametrize("method, k", [("demodiffusion", 0.4), ("policy", 1.0)])
def test_policy_methods_run_and_are_deterministic(bear, solver, tiny_policy, method, k) -> None:
    task, human, demo = bear
    short = type(demo)(
        type(demo.retargeted)(demo.retargeted.tcp_poses[:40], demo.retargeted.opening[:40], demo.retargeted.closed[:40],
                              demo.retargeted.degenerate[:40], demo.retargeted.timestamps[:40], demo.retargeted.rate_hz,
                              demo.retargeted.params),
        demo.ik, demo.actions, demo.report,
    )
    paths = []
    for _ in range(2):
        env = TaskEnv(task, human.layout)
        episode = execute(env, short, ExecutorConfig(method=method, noise_level=k, seed=3), tiny_policy, solver)
        env.close()
        assert episode.steps == 39 and len(episode.replans) == 5
        assert [r.frame for r in episode.replans] == [0, 8, 16, 24, 32]  # re-plan every 8 steps, not every step
        assert episode.replans[0].refined.shape == (10, 8)
        assert not np.allclose(episode.replans[0].refined, episode.replans[0].retargeted)
        paths.append(episode.tcp_path)
    np.testing.assert_array_equal(paths[0], paths[1])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(method="teleport"), "method"),
        (dict(method="demodiffusion", noise_level=0.0), "0 < k < 1"),
        (dict(method="demodiffusion", noise_level=1.2), "noise_level"),
        (dict(open_loop=11), "open_loop"),
        (dict(draws=0), "draws"),
        (dict(draws=2.0), "draws"),
    ],
)
def test_bad_configs(kwargs, match) -> None:
    with pytest.raises(ValidationError, match=match):
        ExecutorConfig(**kwargs)


def test_draws_reach_refinement(bear, solver, tiny_policy, monkeypatch) -> None:
    """The executor hands `draws` to every refinement, and the averaged chunk is what runs."""
    from demodiffusion_core import rollout
    from demodiffusion_core.refine import refine

    task, human, demo = bear
    seen: list[int] = []

    def spy(policy, obs, prompt, retargeted, k, generator=None, draws=1):
        seen.append(draws)
        return refine(policy, obs, prompt, retargeted, k, generator, draws=draws)

    monkeypatch.setattr(rollout, "refine", spy)
    env = TaskEnv(task, human.layout)
    episode = execute(env, demo, ExecutorConfig(method="demodiffusion", noise_level=0.4, seed=3, draws=4), tiny_policy, solver)
    env.close()
    assert seen and set(seen) == {4} and len(seen) == len(episode.replans)
    first = episode.replans[0]
    again = refine(tiny_policy, np.stack([rollout.features(first.observation)] * tiny_policy.config.n_obs_steps),
                   first.observation.prompt, first.retargeted, 0.4, torch.Generator().manual_seed(3), draws=4)
    np.testing.assert_allclose(first.refined, again, rtol=0, atol=1e-12)


def test_policy_methods_need_a_policy(bear, solver) -> None:
    task, human, demo = bear
    env = TaskEnv(task, human.layout)
    with pytest.raises(ValidationError, match="needs a policy"):
        execute(env, demo, ExecutorConfig(method="policy"), solver=solver)
    env.close()


def test_limits_hold_whatever_the_policy_outputs(bear, solver, tiny_policy, monkeypatch) -> None:
    """A refinement that asks for 50 rad/s toward the joint limits: the robot interface
    clips velocities, keeps joints inside their limits and the TCP inside its box."""
    import demodiffusion_core.rollout as rollout

    def wild(policy, obs, prompt, retargeted, k, generator=None, draws=1):
        out = np.array(retargeted)
        out[:, :7] = 50.0 * np.sign(np.arange(7) - 3 + 0.5)
        return out

    monkeypatch.setattr(rollout, "refine", wild)
    task, human, demo = bear
    env = TaskEnv(task, human.layout)
    seen = []
    execute(env, demo, ExecutorConfig(method="demodiffusion", noise_level=0.5), tiny_policy, solver,
            on_step=lambda obs: seen.append(obs.robot))
    limits, box = env.robot.limits, env.robot.config.workspace
    env.close()
    q = np.array([r.q for r in seen])
    dq = np.array([r.dq for r in seen])
    tcp = np.array([r.tcp_pose[:3, 3] for r in seen])
    # the servo targets stay 0.01 rad inside the limits; the measured joints may pass
    # them by a few mrad (MuJoCo's soft joint-limit constraint; 6 mrad measured here)
    assert np.all(q >= limits.lower - 0.01) and np.all(q <= limits.upper + 0.01)
    # commands are clipped to the URDF velocity limits; the measured joints overshoot them
    # by up to ~22 % in the servo's transient under a full-speed command (measured here;
    # a known limitation of the simulated servo, see the issue note)
    assert np.all(np.abs(dq) <= limits.velocity * 1.3)
    assert np.all(np.abs(np.diff(q, axis=0)) * 15.0 <= limits.velocity * 1.3)
    assert np.all(tcp >= np.array(box.lower) - 0.01) and np.all(tcp <= np.array(box.upper) + 0.01)


def test_rollout_cli_takes_open_loop(capsys) -> None:
    """`rollout --open-loop 1` re-plans every step and says so in its JSON; a bad value is refused."""
    import json

    from app.cli import main

    assert main(["rollout", "--task", "pick_bear", "--methods", "kinematic", "--open-loop", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["open_loop"] == 1 and out["rollouts"][0]["steps"] > 100
    assert main(["rollout", "--task", "pick_bear", "--methods", "kinematic", "--open-loop", "0", "--json"]) == 2
    assert "open_loop: 0, expected 1..horizon" in capsys.readouterr().err
