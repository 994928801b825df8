"""Benchmark: the studio's s*/S slider, from the slider event to the redrawn scene.

A real viser viewer over a real StudioService (bundled policy, the authors'
closelaptop demo, 282 frames) on a temp folder. Measured server-side by the viewer's
own `RedrawStats`: `total` runs from the slider's on_update to the scene update call
returning; `preview` is the service's preview (all chunks refined in one batched
policy call); `draw` the scene update. A preview depends on k only through
s* = round(S k), so a demo has S + 1 of them per seed. Two sessions:
- prefetch off: single moves to every level once, each for the first time (the policy
  runs: what the first visit of a level costs), then a drag (values every 1/30 s; stale
  ones are dropped by the latest-wins worker; levels seen before come from the cache);
- prefetch on (the studio's default): the service computes every level in idle time
  after the demo is picked (its duration is reported), then the same moves.
Target: total p50 < 150 ms on this CPU.
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

TARGET_P50_MS = 150.0
DRAG_HZ = 30.0


def _slider_session(prefetch: bool, repeats: int) -> dict:
    """One viewer over one service; the figures of single moves and of a drag."""
    from app.studio import launch_viewer
    from server.service import ServiceConfig, StudioService

    root = Path(tempfile.mkdtemp(prefix="bench-studio-"))
    demo = Path(__file__).resolve().parents[1] / "demodiffusion_core" / "data" / "closelaptop_righthand_3d_keypoints.npy"
    service = StudioService(ServiceConfig(data_dir=root / "recordings", seed_examples=False,
                                          prefetch_previews=prefetch))
    service.start()
    viewer = None
    try:
        info = service.import_demo(demo.read_bytes(), demo.name, "close_laptop")
        viewer = launch_viewer(service, port=0)
        viewer.pick_demo(info.id)
        viewer.wait_idle(120)  # the first preview loads the policy and plans the chunks
        start = time.perf_counter()
        service.wait_prefetched(300)
        prefetch_s = time.perf_counter() - start
        S = service.policies()[0].steps
        rng = np.random.default_rng(0)
        levels = rng.permutation(np.arange(1, S + 1))  # every level but 0 (trivial) once: never shown before
        viewer.stats.clear()
        for n in levels:
            viewer.set_noise_level(float(n) / S)
            viewer.wait_idle(60)
        single = viewer.stats.summary()
        viewer.stats.clear()
        for k in np.linspace(0.1, 0.9, 6 * repeats):
            viewer.set_noise_level(round(float(k), 3))
            time.sleep(1.0 / DRAG_HZ)
        viewer.wait_idle(60)
        drag = viewer.stats.summary() | {"events": 6 * repeats, "event_hz": DRAG_HZ}
        return {"demo_frames": info.frames, "levels": int(S), "prefetch_s": prefetch_s, "single": single, "drag": drag}
    finally:
        if viewer is not None:
            viewer.close()
        service.close()
        shutil.rmtree(root, ignore_errors=True)


def run(repeats: int = 5) -> dict:
    threads = 1  # as `demodiffusion studio` runs it (two threads thrash on the shared 2 cores)
    torch.set_num_threads(threads)
    cold = _slider_session(False, repeats)
    warm = _slider_session(True, repeats)
    return {
        "demo_frames": cold["demo_frames"],
        "threads": threads,
        "levels": cold["levels"],
        "single": cold["single"],
        "drag": cold["drag"],
        "prefetched": {"prefetch_s": warm["prefetch_s"], "single": warm["single"], "drag": warm["drag"]},
        "target_p50_ms": TARGET_P50_MS,
        "meets_target": bool(cold["single"]["total"]["p50_ms"] < TARGET_P50_MS),
        "meets_target_prefetched": bool(warm["single"]["total"]["p50_ms"] < TARGET_P50_MS),
    }


def describe(r: dict) -> str:
    def row(name: str, s: dict) -> str:
        return f"  {name:8s} p50 {s['p50_ms']:7.1f} ms   p95 {s['p95_ms']:7.1f} ms   (n = {s['count']})"

    s, d, p = r["single"], r["drag"], r["prefetched"]
    lines = [f"studio s*/S slider -> redraw, server-side ({r['demo_frames']}-frame demo, {r['threads']} torch thread,"
             f" {r['levels']} noise levels)",
             "no prefetch, each level for the first time (the policy runs):",
             row("total", s["total"]), row("preview", s["preview"]), row("draw", s["draw"]),
             f"  drag at {d['event_hz']:.0f} Hz ({d['events']} events, {d['dropped']} dropped as stale):",
             row("total", d["total"]),
             f"with prefetch (every level computed in idle time, {p['prefetch_s']:.1f} s after the demo is picked):",
             row("total", p["single"]["total"]), row("drag", p["drag"]["total"]),
             f"target: total p50 < {r['target_p50_ms']:.0f} ms -> first time {'met' if r['meets_target'] else 'NOT met'}, "
             f"prefetched {'met' if r['meets_target_prefetched'] else 'NOT met'}"]
    return "\n".join(lines)
