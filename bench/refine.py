"""Benchmark: DemoDiffusion refinement against a full base-policy sample (see bench.policy)."""
from __future__ import annotations

from bench.policy import describe, run

__all__ = ["describe", "run"]
