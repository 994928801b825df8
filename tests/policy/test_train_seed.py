"""`train --seed`: several trainings of one recipe, and a resume that cannot mix them."""
from __future__ import annotations

import json

import pytest
import torch

from app.cli import main
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.checkpoint import load_policy, read_checkpoint
from demodiffusion_core.policy.config import get_config
from demodiffusion_core.policy.train import train
from tests.policy.conftest import write_dataset
from tests.policy.test_policy import _stop_at


def test_the_seed_flag_gives_another_training_of_the_same_recipe(toy_dataset, tmp_path, capsys) -> None:
    runs = {}
    for seed in (None, 0, 1):
        out = tmp_path / f"seed-{seed}.ckpt"
        argv = ["train", "--config", "tiny", "--data", str(toy_dataset), "--out", str(out), "--steps", "4", "--json"]
        assert main(argv + ([] if seed is None else ["--seed", str(seed)])) == 0
        assert json.loads(capsys.readouterr().out)["steps"] == 4
        runs[seed] = read_checkpoint(out)
    assert runs[None]["config"]["seed"] == 0 and runs[1]["config"]["seed"] == 1
    weights = {s: r["state_dict"] for s, r in runs.items()}
    assert all(torch.equal(weights[None][k], weights[0][k]) for k in weights[0])  # the default is seed 0
    assert not all(torch.equal(weights[1][k], weights[0][k]) for k in weights[0])
    assert runs[1]["dataset_hash"] == runs[0]["dataset_hash"]
    policy, _ = load_policy(tmp_path / "seed-1.ckpt")
    assert policy.config.with_(seed=0) == get_config("tiny").with_(train_steps=4)  # nothing else changed


def test_a_negative_seed_is_refused(toy_dataset, tmp_path, capsys) -> None:
    assert main(["train", "--config", "tiny", "--data", str(toy_dataset), "--out", str(tmp_path / "x.ckpt"),
                 "--seed", "-1"]) == 2
    assert "--seed: -1, expected an integer >= 0" in capsys.readouterr().err
    assert not (tmp_path / "x.ckpt").exists()


def test_resume_refuses_a_state_of_another_seed_or_dataset(toy_dataset, encoder, tmp_path) -> None:
    config = get_config("tiny").with_(train_steps=40)
    out = tmp_path / "r.ckpt"
    with pytest.raises(KeyboardInterrupt):
        train(config, toy_dataset, out, encoder=encoder, checkpoint_every=20, progress=_stop_at(25))
    state = out.with_name(out.name + ".state")
    before = state.read_bytes()
    with pytest.raises(ValidationError, match=r"seed 0 \(this run: 1\)"):
        train(config.with_(seed=1), toy_dataset, out, encoder=encoder, resume=True)
    other = write_dataset(tmp_path / "other", seed=5)
    with pytest.raises(ValidationError, match="datasets with hash"):
        train(config, other, out, encoder=encoder, resume=True)
    assert state.read_bytes() == before and not out.exists()  # nothing stored was touched
    assert train(config, toy_dataset, out, encoder=encoder, resume=True).steps == 40
