"""Policy: training, checkpoints, normalizer, sampling and the noise-level limits."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.policy.checkpoint import load_policy, read_checkpoint, save_checkpoint
from demodiffusion_core.policy.config import get_config
from demodiffusion_core.policy.data import action_chunks, load_windows
from demodiffusion_core.policy.normalizer import Normalizer
from demodiffusion_core.policy.train import train
from tests.policy.conftest import tiny_config


@pytest.fixture(scope="module", params=["tiny", "tiny-flow", "tiny-sample", "tiny+position"])
def trained(request, toy_dataset, encoder, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / f"{request.param}.ckpt"
    config = tiny_config(request.param).with_(train_steps=150)
    result = train(config, toy_dataset, out, encoder=encoder)
    policy, meta = load_policy(out)
    return result, policy, meta, out


def test_loss_falls_for_both_objectives(trained) -> None:
    result, _, meta, _ = trained
    assert result.steps == 150
    assert result.final_loss < 0.8 * result.initial_loss
    assert meta["train"]["steps"] == 150 and len(meta["dataset_hash"]) == 64


def test_checkpoint_round_trips_bit_for_bit(trained, tmp_path) -> None:
    result, policy, meta, path = trained
    again = tmp_path / "again.ckpt"
    save_checkpoint(policy, again, dataset_hash=meta["dataset_hash"], train_record=meta["train"])
    a, b = read_checkpoint(path), read_checkpoint(again)
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    for key in ("config", "obs_normalizer", "action_normalizer", "prompt_embeddings", "dataset_hash", "train"):
        assert a[key] == b[key], key


def test_sampling_is_deterministic_for_a_seed(trained, toy_dataset) -> None:
    _, policy, _, _ = trained
    w = load_windows(toy_dataset, policy.config.horizon, policy.config.n_obs_steps)
    obs = w.obs[:4]
    a = policy.sample(obs, "reach the left target", generator=torch.Generator().manual_seed(3))
    b = policy.sample(obs, "reach the left target", generator=torch.Generator().manual_seed(3))
    c = policy.sample(obs, "reach the left target", generator=torch.Generator().manual_seed(4))
    assert a.shape == (4, 10, 8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all((a[..., 7] >= 0) & (a[..., 7] <= 1))


def test_noise_level_limits(trained, toy_dataset) -> None:
    """k = 1 is the plain base policy exactly (whatever init); k = 0 returns the init."""
    _, policy, _, _ = trained
    w = load_windows(toy_dataset, policy.config.horizon, policy.config.n_obs_steps)
    obs, init = w.obs[:3], w.actions[10:13]
    plain = policy.sample(obs, "reach the right target", generator=torch.Generator().manual_seed(7))
    level1 = policy.sample(obs, "reach the right target", init_actions=init, noise_level=1.0,
                           generator=torch.Generator().manual_seed(7))
    np.testing.assert_array_equal(plain, level1)
    np.testing.assert_array_equal(policy.sample(obs, "reach the right target", init_actions=init, noise_level=0.0), init)
    # in between: the refined chunk stays closer to the init than the base policy does
    mid = policy.sample(obs, "reach the right target", init_actions=init, noise_level=0.2,
                        generator=torch.Generator().manual_seed(7))
    assert np.abs(mid - init).mean() < np.abs(plain - init).mean()


def test_batched_prompts_and_bad_input(trained, toy_dataset) -> None:
    _, policy, _, _ = trained
    w = load_windows(toy_dataset, policy.config.horizon, policy.config.n_obs_steps)
    out = policy.sample(w.obs[:2], ["reach the left target", "reach the right target"],
                        generator=torch.Generator().manual_seed(0))
    assert out.shape == (2, 10, 8)
    with pytest.raises(ValidationError, match="noise_level"):
        policy.sample(w.obs[:1], "x", init_actions=w.actions[:1], noise_level=1.5)
    with pytest.raises(ValidationError, match="init_actions: required"):
        policy.sample(w.obs[:1], "reach the left target", noise_level=0.5)
    with pytest.raises(ValidationError, match="init_actions: shape"):
        policy.sample(w.obs[:1], "reach the left target", init_actions=np.zeros((1, 9, 8)), noise_level=0.5)
    with pytest.raises(ValidationError, match="obs: shape"):
        policy.sample(np.zeros((1, 3, 28)), "reach the left target")
    bad = w.obs[:1].copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValidationError, match="non-finite"):
        policy.sample(bad, "reach the left target")


def test_normalizer_inverts_exactly() -> None:
    x = np.random.default_rng(0).normal(size=(100, 8)) * [1, 2, 3, 4, 5, 6, 7, 0]
    n = Normalizer.fit(x)
    y = n.normalize(x)
    assert y[:, :7].min() == pytest.approx(-1) and y[:, :7].max() == pytest.approx(1)
    np.testing.assert_allclose(n.denormalize(y), x, rtol=0, atol=1e-12)
    t = torch.from_numpy(x)
    torch.testing.assert_close(n.denormalize(n.normalize(t)), t, rtol=0, atol=1e-12)
    assert Normalizer.from_dict(n.to_dict()).half_range.tolist() == n.half_range.tolist()


def test_action_chunks_hold_still_past_the_end() -> None:
    a = np.arange(24, dtype=float).reshape(3, 8)
    c = action_chunks(a, 4)
    assert c.shape == (3, 4, 8)
    np.testing.assert_array_equal(c[0, :3], a)
    np.testing.assert_array_equal(c[2, 1:, :7], 0.0)
    np.testing.assert_array_equal(c[2, 1:, 7], a[-1, 7])


def test_training_is_deterministic_and_resumable(toy_dataset, encoder, tmp_path) -> None:
    config = get_config("tiny").with_(train_steps=40)
    a = train(config, toy_dataset, tmp_path / "a.ckpt", encoder=encoder)
    b = train(config, toy_dataset, tmp_path / "b.ckpt", encoder=encoder)
    assert a.losses == b.losses


def _stop_at(step_to_stop: int):
    def progress(step: int, loss: float) -> None:
        if step == step_to_stop:
            raise KeyboardInterrupt

    return progress


def test_resume_gives_the_same_result(toy_dataset, encoder, tmp_path) -> None:
    config = get_config("tiny").with_(train_steps=40)
    straight = train(config, toy_dataset, tmp_path / "s.ckpt", encoder=encoder)
    with pytest.raises(KeyboardInterrupt):
        train(config, toy_dataset, tmp_path / "r.ckpt", encoder=encoder, checkpoint_every=20, progress=_stop_at(25))
    assert (tmp_path / "r.ckpt.state").is_file()
    resumed = train(config, toy_dataset, tmp_path / "r.ckpt", encoder=encoder, resume=True)
    assert resumed.steps == 40
    a, b = read_checkpoint(tmp_path / "s.ckpt"), read_checkpoint(tmp_path / "r.ckpt")
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    assert straight.losses == resumed.losses


def test_bad_checkpoint_and_dataset(tmp_path) -> None:
    bad = tmp_path / "x.ckpt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(DemoFormatError, match="not a readable policy checkpoint"):
        load_policy(bad)
    with pytest.raises(DemoFormatError, match="no such checkpoint"):
        load_policy(tmp_path / "missing.ckpt")
    with pytest.raises(DemoFormatError, match="manifest"):
        load_windows(tmp_path, 10, 2)
    with pytest.raises(ValidationError, match="unknown"):
        get_config("huge")


@pytest.mark.parametrize("mode", ["minmax", "quantile", "std"])
def test_normalizer_modes_against_numpy(mode) -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0.1, 0.2, (2000, 3)), [[2.6, -2.6, 2.6]]])  # one extreme sample
    n = Normalizer.fit(x, mode)
    if mode == "minmax":
        lo, hi = x.min(0), x.max(0)
    elif mode == "quantile":
        lo, hi = np.quantile(x, [0.01, 0.99], axis=0)
    else:
        lo, hi = x.mean(0) - x.std(0), x.mean(0) + x.std(0)
    np.testing.assert_allclose(n.center, (lo + hi) / 2)
    np.testing.assert_allclose(n.half_range, (hi - lo) / 2)
    np.testing.assert_allclose(n.denormalize(n.normalize(x)), x, atol=1e-12)
    if mode != "minmax":  # the extreme sample no longer sets the scale
        assert np.all(n.half_range < 1.0) and Normalizer.fit(x).half_range.min() > 1.5
    with pytest.raises(ValidationError, match="normalization mode"):
        Normalizer.fit(x, "robust")


def test_checkpoints_without_the_new_fields_load_with_their_legacy_recipe() -> None:
    from demodiffusion_core.policy.config import PolicyConfig

    legacy = {k: v for k, v in get_config("default").to_dict().items()
              if k not in ("action_normalization", "prediction", "clip_sample")}
    c = PolicyConfig.from_dict(legacy)
    assert (c.action_normalization, c.prediction, c.clip_sample) == ("minmax", "epsilon", 1.0)
    d = get_config("default")
    assert (d.action_normalization, d.prediction, d.clip_sample) == ("std", "epsilon", 5.0)
    with pytest.raises(ValidationError, match="prediction"):
        d.with_(prediction="v")


def test_fine_tuning_keeps_the_checkpoint_and_adds_new_prompts(trained, toy_dataset, encoder, tmp_path) -> None:
    import json

    _, base, _, ckpt = trained
    # the same episodes under a new prompt: a "new task" for the checkpoint
    data = tmp_path / "new"
    (data / "episodes").mkdir(parents=True)
    manifest = json.loads((toy_dataset / "manifest.json").read_text())
    for e in manifest["episodes"][:2]:
        with np.load(toy_dataset / e["file"]) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["prompt"] = np.str_("reach the new target")
        np.savez(data / e["file"], **arrays)
    manifest["episodes"] = manifest["episodes"][:2]
    (data / "manifest.json").write_text(json.dumps(manifest))
    out = tmp_path / "tuned.ckpt"
    result = train(get_config("tiny").with_(train_steps=5), data, out, encoder=encoder, init=ckpt)
    tuned, meta = load_policy(out)
    assert result.steps == 5 and meta["train"]["init"] == str(ckpt)
    assert tuned.config.down_dims == base.config.down_dims and tuned.config.objective == base.config.objective
    np.testing.assert_array_equal(tuned.action_normalizer.half_range, base.action_normalizer.half_range)
    assert set(base.prompt_embeddings) < set(tuned.prompt_embeddings)
    assert "reach the new target" in tuned.prompt_embeddings
    assert meta["train"]["training_tasks"] == ["toy"]


def test_windows_of_several_dataset_folders(tmp_path) -> None:
    """Two folders train together: every window of each, in the order given; one
    folder alone keeps its own hash; a folder named twice is refused."""
    from tests.policy.conftest import write_dataset

    a = write_dataset(tmp_path / "a", episodes=3, steps=20, seed=1)
    b = write_dataset(tmp_path / "b", episodes=2, steps=25, seed=2)
    wa, wb = load_windows(a, 10, 2), load_windows(b, 10, 2)
    both = load_windows([a, b], 10, 2)
    assert len(both) == len(wa) + len(wb) == 3 * 20 + 2 * 25
    np.testing.assert_array_equal(both.actions, np.concatenate([wa.actions, wb.actions]))
    np.testing.assert_array_equal(both.obs, np.concatenate([wa.obs, wb.obs]))
    assert load_windows([a], 10, 2).dataset_hash == wa.dataset_hash != both.dataset_hash
    with pytest.raises(DemoFormatError, match="named more than once"):
        load_windows([a, tmp_path / "a" / ".." / "a"], 10, 2)
    with pytest.raises(DemoFormatError, match="no dataset folder"):
        load_windows([], 10, 2)
