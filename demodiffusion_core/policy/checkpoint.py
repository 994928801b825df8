"""One-file policy checkpoints: config, EMA weights, normalizers, prompt embeddings,
dataset hash, code version and the training record.

The file is a `torch.save` archive of plain tensors, lists and strings, loaded with
`weights_only=True` (no pickled code runs on load). Writes are atomic.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import torch

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.policy.config import PolicyConfig
from demodiffusion_core.policy.normalizer import Normalizer
from demodiffusion_core.policy.policy import DiffusionPolicy
from demodiffusion_core.policy.text import TEXT_ENCODER
from demodiffusion_core.version import code_version

FORMAT = "demodiffusion-policy"
FORMAT_VERSION = 1
#: Config fields that change how a trained network is sampled, not what it learned.
SAMPLING_FIELDS: tuple[str, ...] = ("clip_sample", "clip_to_chunk")


def save_checkpoint(policy: DiffusionPolicy, path: str | os.PathLike, *, dataset_hash: str, train_record: dict) -> Path:
    """Write the policy (its current weights: pass the EMA model) to one file."""
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": policy.config.to_dict(),
        "state_dict": {k: v.detach().clone().contiguous() for k, v in policy.state_dict().items()},
        "obs_normalizer": policy.obs_normalizer.to_dict(),
        "action_normalizer": policy.action_normalizer.to_dict(),
        "prompt_embeddings": {p: e.tolist() for p, e in sorted(policy.prompt_embeddings.items())},
        "text_encoder": TEXT_ENCODER,
        "dataset_hash": dataset_hash,
        "code_version": code_version(),
        "train": train_record,
    }
    return atomic_write(path, lambda f: torch.save(payload, f))


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The raw checkpoint dictionary (validated format)."""
    path = Path(path)
    if not path.is_file():
        raise DemoFormatError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt archive
        raise DemoFormatError(f"{path}: not a readable policy checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise DemoFormatError(f"{path}: not a {FORMAT} checkpoint")
    if payload.get("format_version") != FORMAT_VERSION:
        raise DemoFormatError(f"{path}: format version {payload.get('format_version')}, expected {FORMAT_VERSION}")
    return payload


def load_policy(path: str | os.PathLike) -> tuple[DiffusionPolicy, dict]:
    """The policy in eval mode and the checkpoint's metadata (everything but weights)."""
    payload = read_checkpoint(path)
    policy = DiffusionPolicy(
        PolicyConfig.from_dict(payload["config"]),
        Normalizer.from_dict(payload["obs_normalizer"]),
        Normalizer.from_dict(payload["action_normalizer"]),
        {p: np.asarray(e, dtype=np.float32) for p, e in payload["prompt_embeddings"].items()},
    )
    policy.load_state_dict(payload["state_dict"])
    policy.eval()
    meta = {k: v for k, v in payload.items() if k != "state_dict"}
    return policy, meta


def derive_checkpoint(path: str | os.PathLike, out: str | os.PathLike, **sampling: object) -> Path:
    """Write a copy of the checkpoint at `path` to `out` with sampling settings changed
    (`SAMPLING_FIELDS`, e.g. clip_to_chunk=True); weights, normalizers, prompts and the
    training record are the source's. The copy records `derived_from`: the source's
    sha256, its code version and the changes. `out` must not be the source."""
    path, out = Path(path), Path(out)
    unknown = sorted(set(sampling) - set(SAMPLING_FIELDS))
    if unknown or not sampling:
        raise ValidationError(f"sampling settings: {unknown or 'none'}, expected some of {', '.join(SAMPLING_FIELDS)}")
    if out.resolve() == path.resolve():
        raise ValidationError(f"out: {out} is the source checkpoint, expected a new file (the source is kept)")
    payload = read_checkpoint(path)
    config = {**payload["config"], **sampling}
    PolicyConfig.from_dict(config)  # a ValidationError naming a bad value
    payload["derived_from"] = {"sha256": file_hash(path), "code_version": payload.get("code_version"),
                               "changes": dict(sampling)}
    payload["config"] = config
    payload["code_version"] = code_version()
    return atomic_write(out, lambda f: torch.save(payload, f))


def file_hash(path: str | os.PathLike) -> str:
    """sha256 of a checkpoint file (logged with every rollout)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
