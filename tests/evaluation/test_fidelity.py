"""Refinement fidelity: the measurement against pinocchio FK and the k = 0 / k = 1 limits."""
import numpy as np
import pinocchio as pin
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.evaluation.fidelity import chunks_from_episodes, measure_level, tcp_after
from demodiffusion_core.robot.model import PandaModel, panda_urdf_path
from tests.policy.conftest import train_tiny_policy, write_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("fidelity")
    _, policy = train_tiny_policy(root)
    data = root / "dataset"
    episodes = []
    for f in sorted((data / "episodes").glob("*.npz")):
        with np.load(f) as z:
            episodes.append({k: z[k] for k in z.files})
    return policy, episodes


def test_tcp_after_matches_pinocchio_fk_of_the_integrated_joints() -> None:
    rng = np.random.default_rng(0)
    q0 = np.array([0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.8]) + rng.normal(0, 0.05, (3, 7))
    v = rng.normal(0, 0.3, (3, 8, 7))
    full = pin.buildModelFromUrdf(str(panda_urdf_path()))
    model = pin.buildReducedModel(full, [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")],
                                  pin.neutral(full))
    data = model.createData()
    frame = model.getFrameId("panda_hand_tcp")
    for i in range(3):
        q_end = q0[i] + v[i].sum(axis=0) / 15.0
        pin.framesForwardKinematics(model, data, q_end)
        np.testing.assert_allclose(tcp_after(PandaModel(), q0[i : i + 1], v[i : i + 1], 1 / 15.0)[0],
                                   data.oMf[frame].translation, atol=1e-12)


def test_chunks_are_taken_at_every_replan(tiny) -> None:
    _, episodes = tiny
    chunks = chunks_from_episodes(episodes, 10, 2, 8)
    steps = len(episodes[0]["actions"])  # 30 per toy episode: re-plans at 0, 8, 16, 24
    assert len(chunks) == len(episodes) * len(range(0, steps - 1, 8))
    np.testing.assert_array_equal(chunks.expert[1], episodes[0]["actions"][8:18])
    np.testing.assert_array_equal(chunks.q[1], episodes[0]["q"][8])
    assert chunks.dt == pytest.approx(1 / 15)


def test_zero_noise_keeps_every_chunk_and_the_base_policy_moves_them(tiny) -> None:
    policy, episodes = tiny
    chunks = chunks_from_episodes(episodes, policy.config.horizon, policy.config.n_obs_steps, 8)
    still = measure_level(policy, chunks, 0.0, seeds=2)
    assert still.median_mm == 0.0 and still.p90_mm == 0.0 and still.gripper_flip_fraction == 0.0
    moved = measure_level(policy, chunks, 1.0, seeds=2)
    assert moved.median_mm > 1.0  # an untrained toy policy does not reproduce the expert
    assert set(moved.per_task_median_mm) == {"toy"}


def test_episodes_at_two_rates_are_refused(tmp_path) -> None:
    data = write_dataset(tmp_path / "d", episodes=2)
    eps = []
    for f in sorted((data / "episodes").glob("*.npz")):
        with np.load(f) as z:
            eps.append({k: z[k] for k in z.files})
    eps[1]["rate_hz"] = np.float64(10.0)
    with pytest.raises(ValidationError, match="control rates"):
        chunks_from_episodes(eps, 10, 2, 8)
    with pytest.raises(ValidationError, match="none given"):
        chunks_from_episodes([], 10, 2, 8)
