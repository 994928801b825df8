"""Per-dimension affine normalization, computed from the dataset.

x_norm = (x - center) / half_range, mapping a range [lo, hi] of each dimension onto
[-1, 1] (dimensions that never vary get half_range 1, so they pass through shifted
only). Two ways to pick [lo, hi] (`NormalizationMode`):

- "minmax": the data's minimum and maximum;
- "quantile": its 1st and 99th percentiles (openpi's choice for pi0-FAST and
  pi0.5). Values outside stay outside [-1, 1]; a few extreme samples (an expert
  action at the joint's velocity limit) then no longer set the scale of every other;
- "std": center = mean, half_range = standard deviation (z-score, openpi's choice
  for pi0). Most values then lie within +-3.

The scale matters for refinement: a noise level k is a noise of fixed size in
normalized units, so the wider the range, the larger the noise in rad/s, and the
more of a demonstration's chunk is drowned before denoising starts (DESIGN.md 7).
Both directions run in float64, so denormalize(normalize(x)) == x to rounding.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from demodiffusion_core.errors import ValidationError

MIN_RANGE = 1e-4
NormalizationMode = Literal["minmax", "quantile", "std"]
#: The percentiles of the "quantile" mode.
QUANTILES = (0.01, 0.99)


@dataclass(frozen=True, eq=False)
class Normalizer:
    """Attributes: center (D,) and half_range (D,) float64."""

    center: np.ndarray
    half_range: np.ndarray

    @classmethod
    def fit(cls, data: np.ndarray, mode: NormalizationMode = "minmax") -> "Normalizer":
        """From (N, D) samples; `mode` picks the range mapped onto [-1, 1]."""
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2 or len(data) == 0 or not np.all(np.isfinite(data)):
            raise ValidationError(f"normalizer data: shape {data.shape}, expected (N, D) finite with N >= 1")
        if mode == "minmax":
            lo, hi = data.min(axis=0), data.max(axis=0)
        elif mode == "quantile":
            lo, hi = np.quantile(data, QUANTILES, axis=0)
        elif mode == "std":
            mean, std = data.mean(axis=0), data.std(axis=0)
            lo, hi = mean - std, mean + std
        else:
            raise ValidationError(f"normalization mode: {mode!r}, expected 'minmax', 'quantile' or 'std'")
        half = (hi - lo) / 2
        half = np.where(half < MIN_RANGE, 1.0, half)
        return cls((hi + lo) / 2, half)

    @property
    def dim(self) -> int:
        return len(self.center)

    def _check(self, x: np.ndarray | torch.Tensor) -> None:
        if x.shape[-1] != self.dim:
            raise ValidationError(f"normalizer input: last dimension {x.shape[-1]}, expected {self.dim}")

    def normalize(self, x: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        self._check(x)
        if isinstance(x, torch.Tensor):
            c, h = torch.as_tensor(self.center, device=x.device), torch.as_tensor(self.half_range, device=x.device)
            return ((x.double() - c) / h).to(x.dtype)
        return (np.asarray(x, dtype=np.float64) - self.center) / self.half_range

    def denormalize(self, x: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        self._check(x)
        if isinstance(x, torch.Tensor):
            c, h = torch.as_tensor(self.center, device=x.device), torch.as_tensor(self.half_range, device=x.device)
            return (x.double() * h + c).to(x.dtype)
        return np.asarray(x, dtype=np.float64) * self.half_range + self.center

    def to_dict(self) -> dict:
        return {"center": self.center.tolist(), "half_range": self.half_range.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "Normalizer":
        return cls(np.asarray(data["center"], dtype=np.float64), np.asarray(data["half_range"], dtype=np.float64))
