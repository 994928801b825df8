"""Benchmark: what serving the policy over openpi's websocket protocol costs on loopback.

Side by side in one run, the same policy object, the same inputs and seeds:
- in process: `policy.sample(...)`;
- remote: `RemotePolicy(ws://127.0.0.1:PORT).sample(...)` against `PolicyServer` in a
  second process (`demodiffusion policy serve`), so client and server do not share a
  Python interpreter.
Cases: k = 0 (no network evaluation: the protocol alone, a msgpack frame each way),
refinement at k = 0.2 and 0.4, the base policy (k = 1), and a preview-sized batch of 36
chunks at k = 0.2. The overhead is remote minus in-process, per call (best of repeats, measured
alternately so that the load of a shared machine falls on both alike).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

PROMPT = "close the laptop"


def _best_pair(local, remote, repeats: int) -> tuple[float, float]:
    """Best-of-`repeats` seconds of each, measured alternately (the load on a shared
    machine then hits both alike), after one warm-up call each."""
    local(), remote()
    best_local = best_remote = float("inf")
    for _ in range(repeats):
        for fn, which in ((local, 0), (remote, 1)):
            start = time.perf_counter()
            fn()
            dt = time.perf_counter() - start
            if which == 0:
                best_local = min(best_local, dt)
            else:
                best_remote = min(best_remote, dt)
    return best_local, best_remote


def _start_server(threads: int) -> tuple[subprocess.Popen, str]:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "policy", "serve", "--port", "0", "--threads", str(threads),
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    line = proc.stdout.readline()
    if not line:
        proc.kill()
        raise RuntimeError("bench remote_policy: `demodiffusion policy serve` exited before listening")
    return proc, json.loads(line)["url"]


def run(repeats: int = 5, threads: int = 1) -> dict:
    import torch

    from demodiffusion_core.policy.remote import RemotePolicy, open_policy

    torch.set_num_threads(threads)
    policy = open_policy(None)
    c = policy.config
    rng = np.random.default_rng(0)
    obs = rng.normal(scale=0.3, size=(c.n_obs_steps, c.obs_dim))
    chunk = rng.normal(scale=0.2, size=(c.horizon, c.action_dim))
    obs36 = np.repeat(obs[None], 36, axis=0)
    chunk36 = np.repeat(chunk[None], 36, axis=0)
    cases = [("k=0 (protocol only)", obs, chunk, 0.0), ("k=0.2 refine", obs, chunk, 0.2), ("k=0.4 refine", obs, chunk, 0.4),
             ("k=1 base policy", obs, None, 1.0), ("k=0.2, batch 36 (preview)", obs36, chunk36, 0.2)]
    proc, url = _start_server(threads)
    rows = []
    try:
        with RemotePolicy(url) as remote:
            for name, o, a, k in cases:
                def local(o=o, a=a, k=k) -> None:
                    policy.sample(o, PROMPT, init_actions=a, noise_level=k, generator=torch.Generator().manual_seed(0))

                def wire(o=o, a=a, k=k) -> None:
                    remote.sample(o, PROMPT, init_actions=a, noise_level=k, generator=torch.Generator().manual_seed(0))

                t_local, t_remote = _best_pair(local, wire, repeats)
                rows.append({"case": name, "noise_level": k, "batch": 1 if np.ndim(o) == 2 else len(o),
                             "in_process_ms": 1e3 * t_local, "remote_ms": 1e3 * t_remote,
                             "overhead_ms": 1e3 * (t_remote - t_local)})
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    return {"benchmark": "remote_policy", "url": url, "threads": threads, "repeats": repeats, "cases": rows,
            "control_period_ms": 1e3 / 15}


def describe(r: dict) -> str:
    lines = [f"policy over openpi's websocket protocol, loopback ({r['url']}), {r['threads']} torch thread(s), "
             f"best of {r['repeats']}, alternating:",
             f"  {'case':28s} {'in process':>11s} {'remote':>9s} {'overhead':>9s}"]
    for x in r["cases"]:
        lines.append(f"  {x['case']:28s} {x['in_process_ms']:9.1f} ms {x['remote_ms']:6.1f} ms {x['overhead_ms']:6.1f} ms")
    lines.append(f"  (one 15 Hz control period: {r['control_period_ms']:.1f} ms)")
    return "\n".join(lines)
