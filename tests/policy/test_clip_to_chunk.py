"""Refinement's x0 clamp covering the refined chunk (`PolicyConfig.clip_to_chunk`), the
checkpoints written before it, and `policy sampling`, which copies a checkpoint with it
changed."""
import copy
import json

import numpy as np
import pytest
import torch

from app.cli import main
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.checkpoint import derive_checkpoint, file_hash, load_policy, read_checkpoint
from demodiffusion_core.policy.config import PolicyConfig, get_config
from demodiffusion_core.refine import refine
from tests.policy.conftest import oracle_net, tiny_policy_with_chunks


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_policy_with_chunks(tmp_path_factory.mktemp("clip-to-chunk"))


def _refined_by_oracle(policy, chunks, clip_to_chunk: bool, k: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    twin = copy.deepcopy(policy)
    twin.config = twin.config.with_(clip_to_chunk=clip_to_chunk)
    a = chunks.expert
    eps = torch.randn(a.shape, generator=torch.Generator().manual_seed(0))
    twin.net = oracle_net(eps)
    return a, refine(twin, chunks.obs, list(chunks.prompts), a, k, None, noise=eps.numpy())


def test_a_perfect_denoiser_returns_the_chunk_only_when_the_clamp_covers_it(tiny) -> None:
    _, policy, chunks = tiny
    z = np.abs(policy.normalize_actions(chunks.expert))
    assert z.max() > policy.config.clip_sample  # the toy chunks pass the 5-sigma clamp, as a person's do
    a, kept = _refined_by_oracle(policy, chunks, True)
    np.testing.assert_allclose(kept[..., :7], a[..., :7], atol=1e-5)
    a, cut = _refined_by_oracle(policy, chunks, False)
    beyond = (z > policy.config.clip_sample)[..., :7]
    assert np.abs(cut[..., :7] - a[..., :7])[beyond].min() > 1e-3  # cut wherever the chunk is beyond it
    np.testing.assert_allclose(cut[..., :7][~beyond], a[..., :7][~beyond], atol=1e-5)


def test_the_base_policy_does_not_change(tiny) -> None:
    _, policy, chunks = tiny
    out = []
    for flag in (True, False):
        twin = copy.deepcopy(policy)
        twin.config = twin.config.with_(clip_to_chunk=flag)
        out.append(refine(twin, chunks.obs, list(chunks.prompts), chunks.expert, 1.0, torch.Generator().manual_seed(4)))
    np.testing.assert_array_equal(out[0], out[1])


def test_checkpoints_written_before_the_field_keep_the_fixed_clamp() -> None:
    legacy = {k: v for k, v in get_config("default").to_dict().items() if k != "clip_to_chunk"}
    assert PolicyConfig.from_dict(legacy).clip_to_chunk is False
    assert get_config("default").clip_to_chunk is True
    with pytest.raises(ValidationError, match="clip_to_chunk"):
        get_config("default").with_(clip_to_chunk="yes")


def test_policy_sampling_copies_the_checkpoint_with_the_setting_changed(tiny, tmp_path, capsys) -> None:
    ckpt, policy, chunks = tiny
    source_hash = file_hash(ckpt)
    off = tmp_path / "off.ckpt"
    assert main(["policy", "sampling", "--checkpoint", str(ckpt), "--clip-to-chunk", "off", "--out", str(off),
                 "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["source_sha256"] == source_hash and printed["clip_to_chunk"] is False
    assert file_hash(ckpt) == source_hash  # the source is kept as it was
    copied, meta = load_policy(off)
    assert copied.config.clip_to_chunk is False and policy.config.clip_to_chunk is True
    assert meta["derived_from"] == {"sha256": source_hash, "code_version": read_checkpoint(ckpt)["code_version"],
                                    "changes": {"clip_to_chunk": False}}
    for name, tensor in policy.state_dict().items():
        assert torch.equal(copied.state_dict()[name], tensor)
    g = torch.Generator().manual_seed(1)
    np.testing.assert_array_equal(copied.sample(chunks.obs, list(chunks.prompts), generator=g),
                                  policy.sample(chunks.obs, list(chunks.prompts), generator=torch.Generator().manual_seed(1)))


def test_policy_sampling_refuses_what_it_cannot_do(tiny, tmp_path) -> None:
    ckpt, _, _ = tiny
    with pytest.raises(ValidationError, match="is the source checkpoint"):
        derive_checkpoint(ckpt, ckpt, clip_to_chunk=False)
    with pytest.raises(ValidationError, match="expected some of clip_sample, clip_to_chunk"):
        derive_checkpoint(ckpt, tmp_path / "x.ckpt", train_steps=5)
    with pytest.raises(ValidationError, match="clip_sample"):
        derive_checkpoint(ckpt, tmp_path / "x.ckpt", clip_sample=-1.0)
    assert not (tmp_path / "x.ckpt").exists()
