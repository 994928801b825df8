"""Latency figures kept by the viewer: slider event to finished scene update.

`LatencyStats` keeps the last `maxlen` samples (seconds) of one measured span and
summarizes them in milliseconds. `RedrawStats` holds the three spans of a refined-path
redraw: `total` (the slider's on_update to the scene update call returning), `preview`
(the service's preview call) and `draw` (the scene update itself).
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np


class LatencyStats:
    """Thread-safe ring of duration samples (seconds)."""

    def __init__(self, maxlen: int = 2000) -> None:
        self._samples: deque[float] = deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def record(self, seconds: float) -> None:
        with self._lock:
            self._samples.append(float(seconds))

    def samples(self) -> np.ndarray:
        """(N,) the samples kept, seconds, oldest first."""
        with self._lock:
            return np.array(self._samples, dtype=np.float64)

    def clear(self) -> None:
        with self._lock:
            self._samples.clear()

    def summary(self) -> dict:
        """count, p50_ms, p95_ms, mean_ms, max_ms (None for an empty record)."""
        s = self.samples() * 1e3
        if len(s) == 0:
            return {"count": 0, "p50_ms": None, "p95_ms": None, "mean_ms": None, "max_ms": None}
        return {
            "count": int(len(s)),
            "p50_ms": float(np.percentile(s, 50)),
            "p95_ms": float(np.percentile(s, 95)),
            "mean_ms": float(s.mean()),
            "max_ms": float(s.max()),
        }


@dataclass
class RedrawStats:
    """Spans of the s*/S slider's redraw, plus how many requests were superseded."""

    total: LatencyStats = field(default_factory=LatencyStats)
    preview: LatencyStats = field(default_factory=LatencyStats)
    draw: LatencyStats = field(default_factory=LatencyStats)
    dropped: int = 0

    def summary(self) -> dict:
        return {"total": self.total.summary(), "preview": self.preview.summary(),
                "draw": self.draw.summary(), "dropped": self.dropped}

    def clear(self) -> None:
        for s in (self.total, self.preview, self.draw):
            s.clear()
        self.dropped = 0
