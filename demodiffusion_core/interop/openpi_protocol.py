"""The policy-server contract: openpi's websocket protocol plus DemoDiffusion's fields.

openpi's protocol (`openpi.serving.websocket_policy_server` / `openpi_client.
websocket_client_policy`): the client opens a websocket, the server sends one
msgpack-numpy frame of metadata, then every binary frame the client sends is an
observation dict and is answered by one binary frame holding a dict with "actions".
A text frame from the server is an error message (openpi's client raises it as a
RuntimeError).

What DemoDiffusion needs on top, as optional fields of the same observation dict
(an openpi-style client that leaves them out gets the base policy):

    request  {"observation": (n_obs_steps, obs_dim) float array,
              "prompt": str,
              "init_actions"?: (horizon, action_dim) float array (required when noise_level < 1),
              "noise_level"?: float in [0, 1], default 1 (the base policy),
              "seed"?: int >= 0 (the torch generator of the noise; absent: unseeded)}
    reply    {"actions": (horizon, action_dim) float64, "noise_level": k,
              "denoising_steps": round(S k), "server_timing": {"infer_ms": ...}}

A server whose metadata says "batched": true also takes a leading batch axis:
observation (B, n_obs_steps, obs_dim), init_actions (B, horizon, action_dim), prompt one
string or B strings; the reply's actions are then (B, horizon, action_dim), all rows
drawn from the one seeded generator exactly as `DiffusionPolicy.sample` draws a batch.

The metadata sent on connect holds at least `REQUIRED_METADATA`.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from demodiffusion_core.errors import ValidationError

#: Keys every server's metadata must hold.
REQUIRED_METADATA = ("horizon", "action_dim", "n_obs_steps", "obs_dim")
#: Keys a request may hold (openpi clients may send more: they are refused by name).
REQUEST_KEYS = ("observation", "prompt", "init_actions", "noise_level", "seed")
#: S assumed for a server that does not say: openpi's Pi-0 samplers run 10 Euler steps.
DEFAULT_INFERENCE_STEPS = 10
PROTOCOL = "openpi-websocket+demodiffusion"
PROTOCOL_VERSION = 1


@dataclass(frozen=True)
class PolicySpec:
    """Shapes a policy server works in (from its metadata).

    Attributes:
        horizon: H, actions per chunk. action_dim: values per action (8: DROID).
        n_obs_steps: observation steps conditioned on. obs_dim: values per step.
        inference_steps: S, denoising steps of a full sample (the grid of noise levels
            s*/S); `DEFAULT_INFERENCE_STEPS` when a server does not say.
        name, objective, num_parameters, checkpoint_sha256: descriptive ("" / 0 when
            a server does not say).
        batched: the server takes a leading batch axis.
    """

    horizon: int
    action_dim: int
    n_obs_steps: int
    obs_dim: int
    name: str = "remote"
    objective: str = ""
    inference_steps: int = DEFAULT_INFERENCE_STEPS
    num_parameters: int = 0
    checkpoint_sha256: str = ""
    batched: bool = False

    @classmethod
    def from_metadata(cls, metadata: Any) -> PolicySpec:
        if not isinstance(metadata, Mapping):
            raise ValidationError(f"metadata: a {type(metadata).__name__}, expected a dict")
        missing = [k for k in REQUIRED_METADATA if k not in metadata]
        if missing:
            raise ValidationError(f"metadata: missing {', '.join(missing)}; a DemoDiffusion policy server sends "
                                  f"at least {', '.join(REQUIRED_METADATA)}")
        ints = {}
        for k in REQUIRED_METADATA:
            v = metadata[k]
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValidationError(f"metadata: {k} = {v!r}, expected a positive integer")
            ints[k] = int(v)
        return cls(**ints, name=str(metadata.get("name", "remote")), objective=str(metadata.get("objective", "")),
                   inference_steps=int(metadata.get("inference_steps", DEFAULT_INFERENCE_STEPS) or DEFAULT_INFERENCE_STEPS),
                   num_parameters=int(metadata.get("num_parameters", 0) or 0),
                   checkpoint_sha256=str(metadata.get("checkpoint_sha256", "")),
                   batched=bool(metadata.get("batched", False)))


def server_metadata(config: Any, *, num_parameters: int, checkpoint_sha256: str, batched: bool = True) -> dict:
    """The metadata our server sends for a policy with `config` (a PolicyConfig)."""
    return {
        "protocol": PROTOCOL, "protocol_version": PROTOCOL_VERSION,
        "horizon": int(config.horizon), "action_dim": int(config.action_dim),
        "n_obs_steps": int(config.n_obs_steps), "obs_dim": int(config.obs_dim),
        "name": str(config.name), "objective": str(config.objective),
        "inference_steps": int(config.inference_steps), "num_parameters": int(num_parameters),
        "checkpoint_sha256": checkpoint_sha256, "batched": bool(batched),
        "request_keys": list(REQUEST_KEYS),
    }


@dataclass(frozen=True, eq=False)
class InferRequest:
    """One parsed request, always batched.

    Attributes:
        observation: (B, n_obs_steps, obs_dim) float64.
        prompts: B prompts.
        init_actions: (B, horizon, action_dim) float64, or None.
        noise_level: k in [0, 1].
        seed: generator seed, or None.
        batched: the request had a batch axis (the reply keeps it).
    """

    observation: np.ndarray
    prompts: tuple[str, ...]
    init_actions: np.ndarray | None
    noise_level: float
    seed: int | None
    batched: bool


def _float_array(name: str, value: Any, inner: tuple[int, int], batched_ok: bool) -> tuple[np.ndarray, bool]:
    if not isinstance(value, np.ndarray):
        try:
            value = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValidationError(f"{name}: {type(value).__name__}, expected a float array of shape {inner}") from None
    if value.dtype.kind not in "fiu":
        raise ValidationError(f"{name}: dtype {value.dtype}, expected a float array of shape {inner}")
    value = np.asarray(value, dtype=np.float64)
    batched = value.ndim == 3
    if value.shape[-2:] != inner or not (value.ndim == 2 or (batched and batched_ok)):
        want = f"(B, {inner[0]}, {inner[1]}) or {inner}" if batched_ok else str(inner)
        raise ValidationError(f"{name}: shape {value.shape}, expected {want}")
    if not np.all(np.isfinite(value)):
        raise ValidationError(f"{name}: non-finite values, expected finite numbers")
    return (value if batched else value[None]), batched


def parse_infer_request(message: Any, spec: PolicySpec) -> InferRequest:
    """Validate a decoded request against the contract (see the module docstring).

    Raises:
        ValidationError: naming the field, what was sent and what was expected.
    """
    if not isinstance(message, Mapping):
        raise ValidationError(f"request: a {type(message).__name__}, expected a dict with observation and prompt")
    unknown = sorted(str(k) for k in message if k not in REQUEST_KEYS)
    if unknown:
        raise ValidationError(f"request: unknown field(s) {', '.join(unknown)}; expected some of {', '.join(REQUEST_KEYS)}")
    for key in ("observation", "prompt"):
        if key not in message:
            raise ValidationError(f"request: missing {key!r}; expected observation (n_obs_steps, obs_dim) and prompt (str)")
    obs, batched = _float_array("observation", message["observation"], (spec.n_obs_steps, spec.obs_dim), spec.batched)
    B = len(obs)
    prompt = message["prompt"]
    if isinstance(prompt, str):
        prompts = (prompt,) * B
    elif isinstance(prompt, (list, tuple)) and batched and len(prompt) == B and all(isinstance(p, str) for p in prompt):
        prompts = tuple(prompt)
    else:
        raise ValidationError(f"prompt: {prompt!r:.80}, expected a string" + (f" or {B} strings" if batched else ""))
    if not all(p.strip() for p in prompts):
        raise ValidationError("prompt: empty, expected the task instruction")
    k = message.get("noise_level", 1.0)
    if isinstance(k, bool) or not isinstance(k, (int, float, np.integer, np.floating)) or not 0.0 <= float(k) <= 1.0:
        raise ValidationError(f"noise_level: {k!r}, expected a number in [0, 1] (1: the base policy)")
    k = float(k)
    init = None
    if message.get("init_actions") is not None:
        init, init_batched = _float_array("init_actions", message["init_actions"], (spec.horizon, spec.action_dim),
                                          spec.batched)
        if init_batched != batched or len(init) != B:
            raise ValidationError(f"init_actions: shape {np.shape(message['init_actions'])}, expected one chunk per "
                                  f"observation ({'(B, ' if batched else '('}{spec.horizon}, {spec.action_dim}))")
    if k < 1.0 and init is None:
        raise ValidationError(f"init_actions: required when noise_level < 1 (got {k}); send the chunk to refine")
    seed = message.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63):
        raise ValidationError(f"seed: {seed!r}, expected an integer in [0, 2^63)")
    return InferRequest(obs, prompts, init, k, None if seed is None else int(seed), batched)


def infer_request(observation: np.ndarray, prompt: str | list[str], init_actions: np.ndarray | None,
                  noise_level: float, seed: int | None) -> dict:
    """The request dict a client sends (float64 arrays; optional fields left out when unset)."""
    msg: dict = {"observation": np.ascontiguousarray(observation, dtype=np.float64), "prompt": prompt,
                 "noise_level": float(noise_level)}
    if init_actions is not None:
        msg["init_actions"] = np.ascontiguousarray(init_actions, dtype=np.float64)
    if seed is not None:
        msg["seed"] = int(seed)
    return msg
