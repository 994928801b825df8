"""Start postures of expert episodes: drawn in the region, reproducible, checked by FK."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.model import HOME_Q, PandaModel
from demodiffusion_core.sim.dataset import DatasetConfig, plan_jobs
from demodiffusion_core.sim.episodes import episode_seed_sequence, run_expert_episode
from demodiffusion_core.sim.start_pose import StartRegion, sample_start_q
from demodiffusion_core.sim.tasks import make_task


@pytest.fixture(scope="module")
def solver() -> IKSolver:
    return IKSolver()


def test_spread_zero_is_the_ready_posture(solver: IKSolver) -> None:
    np.testing.assert_array_equal(sample_start_q(solver, np.random.default_rng(0), 0.0), HOME_Q)


@pytest.mark.parametrize("spread", [0.5, 1.0])
def test_drawn_starts_lie_in_the_region(solver: IKSolver, spread: float) -> None:
    model, region = PandaModel(), StartRegion()
    ready = model.fk(HOME_Q)
    lower, upper = model.limits.lower, model.limits.upper
    offsets, yaws = [], []
    for seed in range(12):
        q = sample_start_q(solver, np.random.default_rng(seed), spread)
        assert np.all(q >= lower) and np.all(q <= upper)
        pose = model.fk(q)  # pinocchio FK, independent of the IK that found q
        offset = pose[:3, 3] - ready[:3, 3]
        assert np.all(offset >= spread * np.asarray(region.position_low) - 1e-3)
        assert np.all(offset <= spread * np.asarray(region.position_high) + 1e-3)
        tilt = np.degrees(np.arccos(np.clip(-pose[2, 2], -1.0, 1.0)))  # approach axis from straight down
        assert tilt <= spread * region.tilt_deg + 0.1
        offsets.append(offset)
        # The turn about the approach axis: the rotation left once the tilt is undone.
        axis = np.cross([0.0, 0.0, -1.0], pose[:3, 2])
        untilt = Rotation.from_rotvec(-np.radians(tilt) * axis / max(np.linalg.norm(axis), 1e-12)).as_matrix()
        turn = Rotation.from_matrix(ready[:3, :3].T @ untilt @ pose[:3, :3]).as_rotvec()
        yaws.append(abs(np.degrees(turn[2])))
        assert np.degrees(np.linalg.norm(turn[:2])) < 0.5  # only about z
    assert max(yaws) <= spread * region.yaw_deg + 0.1
    # The draws spread over the box, not all at one corner.
    assert np.ptp(np.asarray(offsets), axis=0).min() > 0.25 * spread * 0.2


def test_same_seed_same_start(solver: IKSolver) -> None:
    a = sample_start_q(solver, np.random.default_rng(7), 1.0)
    b = sample_start_q(solver, np.random.default_rng(7), 1.0)
    c = sample_start_q(solver, np.random.default_rng(8), 1.0)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_bad_spread_and_unreachable_regions_are_errors(solver: IKSolver) -> None:
    with pytest.raises(ValidationError, match="start_spread: -1.0, expected a scale >= 0"):
        sample_start_q(solver, np.random.default_rng(0), -1.0)
    far = StartRegion(position_low=(3.0, 3.0, 3.0), position_high=(3.1, 3.1, 3.1), attempts=2)
    with pytest.raises(ValidationError, match="no reachable start posture in 2 draws"):
        sample_start_q(solver, np.random.default_rng(0), 1.0, far)
    with pytest.raises(ValidationError, match="start_spread"):
        DatasetConfig(episodes=1, start_spread=-0.5)


def test_expert_episode_starts_at_the_drawn_posture_in_the_same_scene(solver: IKSolver) -> None:
    task = make_task("close_laptop")
    ready = run_expert_episode(task, 3, solver=solver)
    moved = run_expert_episode(task, 3, solver=solver, start_spread=1.0)
    start_seq = episode_seed_sequence(task.name, 3, "eval").spawn(3)[2]
    expected = sample_start_q(solver, np.random.default_rng(start_seq), 1.0)
    np.testing.assert_allclose(moved.q[0], expected, atol=1e-6)
    np.testing.assert_allclose(ready.q[0], HOME_Q, atol=1e-6)
    assert moved.layout == ready.layout  # the start has its own stream: same objects, same places
    assert moved.success


def test_dataset_jobs_carry_the_start_spread() -> None:
    config = DatasetConfig(episodes=4, family="paper", tasks=("close_laptop",), start_spread=0.5)
    assert {job.start_spread for job in plan_jobs(config, [make_task("close_laptop")])} == {0.5}
    assert DatasetConfig(episodes=1).start_spread == 1.0
