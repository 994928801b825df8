"""Benchmark: the studio service's preview latency and rollout throughput.

Measured in one run on this CPU, through `StudioService` with the bundled policy on a
temporary data folder holding the real release demo (T = 282 frames, 36 chunks):
- preview latency (p50, p95 over repeated calls, the k-independent plan cached as in
  the studio) at k = 0, 0.2, 0.4, 0.6, 1.0, against the 150 ms slider target; plus the
  one-off cost of building the plan, and one k through HTTP (FastAPI TestClient) to
  show the REST and JSON overhead;
- rollout throughput: simulated control steps per second of a whole rollout job
  (chunk building, refinement, MuJoCo, MCAP logging with camera images), for
  DemoDiffusion k = 0.4 and the kinematic baseline, on the first 121 demo frames.
Torch threads are left as the caller set them (reported).
"""
from __future__ import annotations

import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np
import torch

LEVELS = (0.0, 0.2, 0.4, 0.6, 1.0)
TARGET_MS = 150.0
ROLLOUT_FRAMES = 121


def _percentiles(samples_ms: list[float]) -> dict:
    a = np.asarray(samples_ms)
    return {"p50_ms": float(np.percentile(a, 50)), "p95_ms": float(np.percentile(a, 95)), "n": len(a)}


def run(repeats: int = 5) -> dict:
    from fastapi.testclient import TestClient

    from server.api import create_app
    from server.schemas import DemoEditsPatch, RolloutRequest
    from server.service import ServiceConfig, StudioService

    n = max(10, 4 * repeats)
    data = (resources.files("demodiffusion_core") / "data" / "closelaptop_righthand_3d_keypoints.npy").read_bytes()
    with tempfile.TemporaryDirectory() as tmp:
        service = StudioService(ServiceConfig(data_dir=Path(tmp) / "data", seed_examples=False))
        service.start()
        try:
            demo = service.import_demo(data, "closelaptop_righthand_3d_keypoints.npy", "close_laptop")
            service.policies()  # load the policy outside the timings
            start = time.perf_counter()
            first = service.preview(demo.id, noise_level=0.0)
            plan_ms = 1e3 * (time.perf_counter() - start)
            preview = {}
            for k in LEVELS:
                times = []
                for seed in range(n):
                    start = time.perf_counter()
                    service.preview(demo.id, noise_level=k, seed=seed)
                    times.append(1e3 * (time.perf_counter() - start))
                preview[str(k)] = _percentiles(times)
            with TestClient(create_app(service, token=None)) as client:
                times = []
                for seed in range(n):
                    start = time.perf_counter()
                    r = client.get(f"/api/demos/{demo.id}/preview", params={"noise_level": 0.4, "seed": seed})
                    times.append(1e3 * (time.perf_counter() - start))
                    assert r.status_code == 200, r.text
            http = _percentiles(times)

            service.edit_demo(demo.id, DemoEditsPatch(trim_end=demo.frames - ROLLOUT_FRAMES))
            rollouts = {}
            for method, k in (("demodiffusion", 0.4), ("kinematic", 0.0)):
                job, rollout_id = service.start_rollout(RolloutRequest(demo_id=demo.id, method=method, noise_level=k))
                done = service.wait_job(job.id, timeout=600)
                if done.state != "succeeded":
                    raise RuntimeError(f"rollout {method} {done.state}: {done.error}")
                info = service.get_rollout(rollout_id)
                rollouts[method] = {"noise_level": k, "steps": info.steps, "seconds": info.seconds,
                                    "steps_per_s": info.sim_steps_per_s, "mcap_bytes": info.mcap_bytes,
                                    "plan_ms_mean": done.result["plan_ms_mean"]}
        finally:
            service.close()
    return {"threads": torch.get_num_threads(), "frames": len(first.timestamps), "chunks": first.chunks,
            "plan_build_ms": plan_ms, "preview": preview, "http_preview_k0.4": http, "target_ms": TARGET_MS,
            "rollout": rollouts, "rollout_frames": ROLLOUT_FRAMES, "control_hz": 15.0}


def describe(r: dict) -> str:
    lines = [f"preview of the release demo (T = {r['frames']}, {r['chunks']} chunks in one batched call, "
             f"{r['threads']} torch threads); first call builds the plan: {r['plan_build_ms']:.0f} ms"]
    for k, p in r["preview"].items():
        flag = "ok" if p["p50_ms"] < r["target_ms"] else "over"
        lines.append(f"  k={float(k):.1f}: p50 {p['p50_ms']:6.1f} ms  p95 {p['p95_ms']:6.1f} ms  "
                     f"(target p50 < {r['target_ms']:.0f} ms: {flag}; n={p['n']})")
    h = r["http_preview_k0.4"]
    lines.append(f"  k=0.4 over HTTP (TestClient, JSON): p50 {h['p50_ms']:.1f} ms  p95 {h['p95_ms']:.1f} ms")
    lines.append(f"rollouts of {r['rollout_frames']} frames (refinement, MuJoCo, MCAP log with images):")
    for method, x in r["rollout"].items():
        lines.append(f"  {method:13s} k={x['noise_level']:.1f}: {x['steps']} steps in {x['seconds']:.2f} s = "
                     f"{x['steps_per_s']:.1f} steps/s ({x['steps_per_s'] / r['control_hz']:.1f}x real time at 15 Hz), "
                     f"plan {x['plan_ms_mean']:.0f} ms/replan, log {x['mcap_bytes'] / 1e6:.1f} MB")
    return "\n".join(lines)
