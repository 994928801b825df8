"""Benchmark: the studio's s*/S slider, from the slider event to the redrawn scene.

A real viser viewer over a real StudioService (bundled policy, the authors'
closelaptop demo, 282 frames) on a temp folder. Measured server-side by the viewer's
own `RedrawStats`: `total` runs from the slider's on_update to the scene update call
returning; `preview` is the service's preview (all chunks refined in one batched
policy call); `draw` the scene update. Two patterns:
- single moves: one value, then wait until drawn (what one click or key press costs),
  first to values never shown before ("cold": the policy runs), then back to the same
  values in another order ("revisit": the service reuses the deterministic preview);
- a drag: values every 1/30 s; stale ones are dropped by the latest-wins worker, and
  the figures are those of the values that were drawn.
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


def run(repeats: int = 5) -> dict:
    from app.studio import launch_viewer
    from server.service import ServiceConfig, StudioService

    threads = 1  # as `demodiffusion studio` runs it (two threads thrash on the shared 2 cores)
    torch.set_num_threads(threads)
    root = Path(tempfile.mkdtemp(prefix="bench-studio-"))
    demo = Path(__file__).resolve().parents[1] / "demodiffusion_core" / "data" / "closelaptop_righthand_3d_keypoints.npy"
    service = StudioService(ServiceConfig(data_dir=root / "recordings", seed_examples=False))
    service.start()
    viewer = None
    try:
        info = service.import_demo(demo.read_bytes(), demo.name, "close_laptop")
        viewer = launch_viewer(service, port=0)
        viewer.pick_demo(info.id)
        viewer.wait_idle(120)  # the first preview loads the policy and plans the chunks
        rng = np.random.default_rng(0)
        grid = np.round(np.arange(0.05, 0.951, 0.01), 2)
        levels = rng.choice(grid, size=min(10 * repeats, len(grid)), replace=False)
        single = {}
        for name, values in (("cold", levels), ("revisit", rng.permutation(levels))):
            viewer.stats.clear()
            for k in values:
                viewer.set_noise_level(float(k))
                viewer.wait_idle(60)
            single[name] = viewer.stats.summary()
        viewer.stats.clear()
        for k in np.linspace(0.1, 0.9, 6 * repeats):
            viewer.set_noise_level(round(float(k), 3))
            time.sleep(1.0 / DRAG_HZ)
        viewer.wait_idle(60)
        drag = viewer.stats.summary()
        return {
            "demo_frames": info.frames,
            "threads": threads,
            "single": single["cold"],
            "revisit": single["revisit"],
            "drag": drag | {"events": 6 * repeats, "event_hz": DRAG_HZ},
            "target_p50_ms": TARGET_P50_MS,
            "meets_target": bool(single["cold"]["total"]["p50_ms"] < TARGET_P50_MS),
            "meets_target_revisit": bool(single["revisit"]["total"]["p50_ms"] < TARGET_P50_MS),
        }
    finally:
        if viewer is not None:
            viewer.close()
        service.close()
        shutil.rmtree(root, ignore_errors=True)


def describe(r: dict) -> str:
    def row(name: str, s: dict) -> str:
        return f"  {name:8s} p50 {s['p50_ms']:7.1f} ms   p95 {s['p95_ms']:7.1f} ms   (n = {s['count']})"

    s, v, d = r["single"], r["revisit"], r["drag"]
    lines = [f"studio s*/S slider -> redraw, server-side ({r['demo_frames']}-frame demo, {r['threads']} torch threads)",
             "single moves to new values (the policy runs):",
             row("total", s["total"]), row("preview", s["preview"]), row("draw", s["draw"]),
             "single moves back to values seen before (preview reused):", row("total", v["total"]),
             f"drag at {d['event_hz']:.0f} Hz ({d['events']} events, {d['dropped']} dropped as stale):",
             row("total", d["total"]), row("preview", d["preview"]),
             f"target: total p50 < {r['target_p50_ms']:.0f} ms -> new values {'met' if r['meets_target'] else 'NOT met'}, "
             f"revisited {'met' if r['meets_target_revisit'] else 'NOT met'}"]
    return "\n".join(lines)
