"""Demonstrator conditioning: a prior told whether a chunk is a robot expert's or a
retargeted person's (`PolicyConfig.demonstrator_conditioning`, docs/protocol.md
amendment 5).

The toy data make the two demonstrators do opposite things from the same
observations (the expert moves every joint at +0.6 rad/s, the person at -0.6), so a
conditioned policy can only fit both by using the label, and an unconditioned one
cannot tell them apart.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.policy.checkpoint import load_policy
from demodiffusion_core.policy.config import DEMONSTRATORS, get_config
from demodiffusion_core.policy.data import load_windows
from demodiffusion_core.policy.train import train
from demodiffusion_core.refine import refine
from tests.policy.conftest import HashingEncoder, write_dataset

PROMPT = "reach the left target"


SPEED = 0.6  # rad/s


def _relabel(folder, demonstrator, velocity=None):
    """Mark a toy dataset folder as `demonstrator`'s (its manifest), optionally
    setting every joint velocity of its actions to `velocity` (rad/s)."""
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["generation"] = {"demonstrator": demonstrator}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    if velocity is not None:
        for f in sorted((folder / "episodes").glob("*.npz")):
            with np.load(f) as z:
                arrays = dict(z)
            arrays["actions"][:, :7] = velocity
            np.savez_compressed(f, **arrays)
    return folder


@pytest.fixture(scope="module")
def two_demonstrators(tmp_path_factory):
    root = tmp_path_factory.mktemp("demonstrators")
    expert = _relabel(write_dataset(root / "expert"), "expert", SPEED)
    person = _relabel(write_dataset(root / "person"), "person", -SPEED)
    return expert, person


@pytest.fixture(scope="module")
def conditioned(two_demonstrators, tmp_path_factory):
    ckpt = tmp_path_factory.mktemp("conditioned") / "c.ckpt"
    # x0 prediction: a tiny epsilon-predicting net does not fit this toy in a test's budget
    # (it must predict the noise exactly at low noise); the conditioning is the same.
    config = get_config("tiny-sample").with_(demonstrator_conditioning=True, train_steps=300)
    train(config, list(two_demonstrators), ckpt, encoder=HashingEncoder())
    policy, meta = load_policy(ckpt)
    policy._encoder = HashingEncoder()
    return policy, meta


def test_windows_carry_each_folders_demonstrator(two_demonstrators):
    expert, person = two_demonstrators
    w = load_windows([expert, person], 10, 2)
    n = len(load_windows(expert, 10, 2))
    assert w.demonstrator_index.shape == (len(w),)
    assert (w.demonstrator_index[:n] == DEMONSTRATORS.index("expert")).all()
    assert (w.demonstrator_index[n:] == DEMONSTRATORS.index("person")).all()
    # A folder whose manifest names no demonstrator (teleoperation, older datasets) is the expert's.
    assert (load_windows(expert, 10, 2).demonstrator_index == 0).all()


def test_an_unknown_demonstrator_in_a_manifest_is_refused(tmp_path):
    folder = _relabel(write_dataset(tmp_path / "d"), "robot dog")
    with pytest.raises(DemoFormatError, match="demonstrator 'robot dog', expected one of expert, person"):
        load_windows(folder, 10, 2)


def test_the_conditioned_prior_does_each_demonstrators_way(conditioned, two_demonstrators):
    """From the same observations (the base policy, k = 1), asking for the expert gives
    the expert's joint velocities and asking for the person the person's."""
    policy, meta = conditioned
    assert meta["config"]["demonstrator_conditioning"] is True
    w = load_windows(two_demonstrators[0], 10, 2)
    rows = np.flatnonzero(w.prompt_index == w.prompts.index(PROMPT))[::7]
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    as_expert = policy.sample(w.obs[rows], PROMPT, generator=g(), demonstrator="expert")[..., :7]
    as_person = policy.sample(w.obs[rows], PROMPT, generator=g(), demonstrator="person")[..., :7]
    assert abs(np.median(as_expert) - SPEED) < 0.25 and abs(np.median(as_person) + SPEED) < 0.25
    # The default is the expert's way.
    np.testing.assert_array_equal(policy.sample(w.obs[rows], PROMPT, generator=g())[..., :7], as_expert)


def test_refine_limits_hold_for_a_conditioned_prior(conditioned, two_demonstrators):
    """k = 0 returns the demo's chunk; k = 1 is the base policy (the expert's way,
    nothing of the demo being left); below 1 the chunk is refined as a person's."""
    policy, _ = conditioned
    w = load_windows(two_demonstrators[1], 10, 2)
    obs, chunk = w.obs[:4], w.actions[:4]
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    np.testing.assert_array_equal(refine(policy, obs, PROMPT, chunk, 0.0, g()), chunk)
    np.testing.assert_array_equal(refine(policy, obs, PROMPT, chunk, 1.0, g()), policy.sample(obs, PROMPT, generator=g()))
    k = 0.5
    np.testing.assert_array_equal(refine(policy, obs, PROMPT, chunk, k, g()),
                                  policy.sample(obs, PROMPT, init_actions=chunk, noise_level=k, generator=g(),
                                                demonstrator="person"))
    as_expert = refine(policy, obs, PROMPT, chunk, k, g(), demonstrator="expert")
    assert np.abs(as_expert - refine(policy, obs, PROMPT, chunk, k, g())).max() > 1e-3


def test_an_unconditioned_prior_ignores_the_demonstrator(two_demonstrators, tmp_path):
    ckpt = tmp_path / "u.ckpt"
    train(get_config("tiny").with_(train_steps=20), list(two_demonstrators), ckpt, encoder=HashingEncoder())
    policy, meta = load_policy(ckpt)
    policy._encoder = HashingEncoder()
    assert policy.demonstrator_embed is None and "demonstrator_embed.weight" not in policy.state_dict()
    assert meta["train"]["examples_per_demonstrator"] == {"expert": 180, "person": 180}
    w = load_windows(two_demonstrators[0], 10, 2)
    obs, chunk = w.obs[:3], w.actions[:3]
    g = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    np.testing.assert_array_equal(refine(policy, obs, PROMPT, chunk, 0.4, g(), demonstrator="expert"),
                                  refine(policy, obs, PROMPT, chunk, 0.4, g(), demonstrator="person"))


def test_bad_demonstrator_names_are_refused(conditioned):
    policy, _ = conditioned
    obs = np.zeros((1, 2, 28))
    with pytest.raises(ValidationError, match="demonstrator: 'human', expected one of expert, person"):
        policy.sample(obs, PROMPT, demonstrator="human")
    with pytest.raises(ValidationError, match="demonstrator: 'human'"):
        refine(policy, obs, PROMPT, np.zeros((1, 10, 8)), 0.2, demonstrator="human")
    with pytest.raises(ValidationError, match="demonstrator_conditioning"):
        get_config("tiny").with_(demonstrator_conditioning="yes")
