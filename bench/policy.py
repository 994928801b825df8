"""Benchmark: sampling latency of the policy, and the speed-up of refinement.

Measured side by side in one run on this CPU:
- a full sample (S steps from pure noise) per chunk at batch 1 and batch 32, for the
  DDIM and the flow-matching objectives, at the default number of steps. Latency does
  not depend on the weights, so the objective not bundled is timed on an untrained
  network of the same architecture;
- DemoDiffusion refinement at k = 0.2 and 0.4 (round(S k) steps) against the full
  sample: the ratio refine / full is expected near k (the paper's S / s* speed-up),
  and both against the 15 Hz control budget (66.7 ms).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from demodiffusion_core.policy.config import PolicyConfig, get_config
from demodiffusion_core.policy.normalizer import Normalizer
from demodiffusion_core.policy.policy import DiffusionPolicy

LEVELS = (0.2, 0.4)
PROMPT = "close the laptop"


def _policy(objective: str) -> DiffusionPolicy:
    """The bundled policy when its objective matches, else an untrained twin."""
    from demodiffusion_core.errors import DemoFormatError
    from demodiffusion_core.policy.bundled import bundled_checkpoint_path
    from demodiffusion_core.policy.checkpoint import load_policy

    try:
        policy, _ = load_policy(bundled_checkpoint_path())
        if policy.config.objective == objective:
            return policy
        config = policy.config.with_(objective=objective)
    except DemoFormatError:
        config = get_config("default").with_(objective=objective)
    return _untrained(config)


def _untrained(config: PolicyConfig) -> DiffusionPolicy:
    torch.manual_seed(0)
    obs = Normalizer(np.zeros(config.network_obs_dim), np.ones(config.network_obs_dim))
    act = Normalizer(np.zeros(config.action_dim), np.ones(config.action_dim))
    return DiffusionPolicy(config, obs, act, {PROMPT: np.ones(384, dtype=np.float32) / np.sqrt(384)}).eval()


def _time(fn, repeats: int) -> float:
    fn()  # warm up
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best * 1e3


def _inputs(policy: DiffusionPolicy, batch: int) -> tuple[np.ndarray, np.ndarray]:
    c = policy.config
    rng = np.random.default_rng(0)
    # The raw observation's columns lead the network's features whatever `obs_features` is.
    obs = policy.obs_normalizer.denormalize(rng.uniform(-1, 1, (batch, c.n_obs_steps, c.network_obs_dim)))[..., :c.obs_dim]
    init = policy.action_normalizer.denormalize(rng.uniform(-1, 1, (batch, c.horizon, c.action_dim)))
    init[..., 7] = np.clip(init[..., 7], 0, 1)
    return obs, init


def run(repeats: int = 5) -> dict:
    result: dict = {"threads": torch.get_num_threads(), "latency_ms": {}}
    for objective in ("ddim", "flow"):
        policy = _policy(objective)
        for batch in (1, 32):
            obs, init = _inputs(policy, batch)
            result["latency_ms"][f"{objective}_b{batch}"] = _time(lambda: policy.sample(obs, PROMPT), repeats)
        if objective == "ddim":
            obs, init = _inputs(policy, 1)
            full = result["latency_ms"]["ddim_b1"]
            refine_ms = {str(k): _time(lambda k=k: policy.sample(obs, PROMPT, init, noise_level=k), repeats) for k in LEVELS}
            result.update({
                "objective": objective,
                "steps": policy.config.inference_steps,
                "full_ms": full,
                "refine_ms": refine_ms,
                "ratio": {k: v / full for k, v in refine_ms.items()},  # expected near k
                "control_budget_ms": 1e3 / 15.0,
                "parameters": policy.num_parameters,
            })
    return result


def describe(r: dict) -> str:
    lines = [f"policy sampling latency per chunk ({r['parameters'] / 1e6:.2f}M parameters, {r['steps']} steps, "
             f"{r['threads']} threads), best of repeats:"]
    for key, ms in r["latency_ms"].items():
        lines.append(f"  {key:10s} {ms:8.1f} ms")
    for k, ms in r["refine_ms"].items():
        lines.append(f"  refine k={k}: {ms:6.1f} ms, refine/full = {r['ratio'][k]:.2f} (expected ~{k}); "
                     f"15 Hz budget {r['control_budget_ms']:.1f} ms")
    return "\n".join(lines)
