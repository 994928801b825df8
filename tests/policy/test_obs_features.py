"""The observation lever (`PolicyConfig.obs_features`): what the network is fed of each
observation vector, checked against homogeneous transforms built independently with
scipy, and through training, saving, loading and sampling."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.config import PolicyConfig, get_config
from demodiffusion_core.policy.features import NETWORK_OBS_DIMS, OBS_DIM, network_features, observation_vector

from .conftest import HashingEncoder


def _scene(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """n random TCP poses (4, 4), targets and goals (3, m), and the observation vectors."""
    tcp = np.tile(np.eye(4), (n, 1, 1))
    tcp[:, :3, :3] = Rotation.random(n, random_state=rng.integers(1 << 31)).as_matrix()
    tcp[:, :3, 3] = rng.uniform([0.3, -0.4, 0.0], [0.8, 0.4, 0.5], (n, 3))
    target, goal = rng.uniform(-0.6, 0.9, (n, 3)), rng.uniform(-0.6, 0.9, (n, 3))
    obj = np.concatenate([target, Rotation.random(n, random_state=1).as_quat()[:, [3, 0, 1, 2]], goal,
                          rng.uniform(0, 1.5, (n, 1))], axis=1)
    obs = observation_vector(rng.uniform(-2, 2, (n, 7)), rng.uniform(0, 1, n), tcp, obj)
    return tcp, target, goal, obs


def _in_frame(pose: np.ndarray, p: np.ndarray) -> np.ndarray:
    """p (n, 3) in the frames `pose` (n, 4, 4), by the inverse homogeneous transform."""
    return np.einsum("nij,nj->ni", np.linalg.inv(pose), np.concatenate([p, np.ones((len(p), 1))], axis=1))[:, :3]


def test_relative_features_are_the_target_and_goal_in_the_tcp_frame() -> None:
    tcp, target, goal, obs = _scene(np.random.default_rng(0), 64)
    feats = network_features(obs, "relative")
    assert feats.shape == (64, NETWORK_OBS_DIMS["relative"]) == (64, OBS_DIM + 6)
    np.testing.assert_array_equal(feats[:, :OBS_DIM], obs)  # the raw vector leads, untouched
    np.testing.assert_allclose(feats[:, OBS_DIM:OBS_DIM + 3], _in_frame(tcp, target), atol=1e-12)
    np.testing.assert_allclose(feats[:, OBS_DIM + 3:], _in_frame(tcp, goal), atol=1e-12)


def test_relative_part_ignores_where_the_whole_scene_is() -> None:
    # move and turn the TCP, the target and the goal together about a vertical axis:
    # what the gripper sees of the objects stays the same, the absolute columns do not
    rng = np.random.default_rng(1)
    tcp, target, goal, obs = _scene(rng, 16)
    move = np.eye(4)
    move[:3, :3] = Rotation.from_euler("z", 0.7).as_matrix()
    move[:3, 3] = [0.12, -0.3, 0.05]
    moved_tcp = move @ tcp

    def moved(p: np.ndarray) -> np.ndarray:
        return p @ move[:3, :3].T + move[:3, 3]

    obj = obs[:, 17:].copy()
    obj[:, 0:3], obj[:, 7:10] = moved(target), moved(goal)
    moved_obs = observation_vector(obs[:, :7], obs[:, 7], moved_tcp, obj)
    a, b = network_features(obs, "relative"), network_features(moved_obs, "relative")
    np.testing.assert_allclose(b[:, OBS_DIM:], a[:, OBS_DIM:], atol=1e-12)
    assert np.abs(b[:, 8:11] - a[:, 8:11]).max() > 0.05


def test_absolute_features_are_the_observation_itself_and_history_shapes_pass_through() -> None:
    obs = _scene(np.random.default_rng(2), 12)[3].reshape(3, 2, 2, OBS_DIM)  # (B, ..., n_obs, 28)
    np.testing.assert_array_equal(network_features(obs, "absolute"), obs)
    assert network_features(obs, "relative").shape == (3, 2, 2, OBS_DIM + 6)
    with pytest.raises(ValidationError, match="obs_features: 'egocentric', expected one of absolute, relative"):
        network_features(obs, "egocentric")


def test_config_checks_round_trips_and_reads_old_checkpoints_as_absolute() -> None:
    with pytest.raises(ValidationError, match="obs_features"):
        PolicyConfig(obs_features="images")
    config = get_config("default-relative")
    assert (config.obs_features, config.network_obs_dim, config.obs_dim) == ("relative", 34, 28)
    assert PolicyConfig.from_dict(config.to_dict()) == config
    legacy = config.to_dict()
    del legacy["obs_features"]
    assert PolicyConfig.from_dict(legacy).obs_features == "absolute"
    assert PolicyConfig().obs_features == "absolute" and PolicyConfig().network_obs_dim == 28
    # the lever changes that one field of the default recipe
    assert config.with_(name="default", obs_features="absolute") == get_config("default")


def test_a_relative_policy_trains_saves_loads_and_takes_the_raw_observation(tmp_path, toy_dataset) -> None:
    import torch

    from demodiffusion_core.policy.checkpoint import load_policy
    from demodiffusion_core.policy.train import train
    from demodiffusion_core.refine import refine

    ckpt = tmp_path / "relative.ckpt"
    train(get_config("tiny").with_(train_steps=20, obs_features="relative"), toy_dataset, ckpt, encoder=HashingEncoder())
    policy, _ = load_policy(ckpt)
    policy._encoder = HashingEncoder()
    assert policy.config.obs_features == "relative"
    assert policy.obs_normalizer.center.shape == (34,)
    # the normalizer holds the statistics of the network's features on the training windows
    z = np.load(sorted((toy_dataset / "episodes").glob("*.npz"))[0])
    raw = observation_vector(z["q"], z["gripper_opening"], z["tcp_pose"], z["object_state"])
    assert np.abs(policy.obs_normalizer.center[OBS_DIM:]).max() > 0  # targets are not at the TCP
    np.testing.assert_allclose(policy.normalize_obs(raw[:2]), policy.obs_normalizer.normalize(network_features(raw[:2], "relative")))

    obs = np.stack([raw[:2], raw[3:5]])  # (B = 2, n_obs = 2, 28): callers pass the raw vector
    base = policy.sample(obs, "reach the left target", generator=torch.Generator().manual_seed(0))
    assert base.shape == (2, 10, 8) and np.all(np.isfinite(base))
    chunk = z["actions"][:10][None].repeat(2, axis=0)
    np.testing.assert_array_equal(refine(policy, obs, "reach the left target", chunk, 0.0), chunk)  # k = 0: the demo
    with pytest.raises(ValidationError, match=r"expected \(B, 2, 28\)"):
        policy.sample(network_features(obs, "relative"), "reach the left target")
