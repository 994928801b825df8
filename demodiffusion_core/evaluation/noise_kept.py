"""How much of its own noise draw refinement keeps: `bench fidelity`'s deviation, taken apart.

Refinement at level k noises a chunk a to x_k and denoises it. Rescaled to the chunk's
own scale, x_k is a + sigma eps in the policy's normalized representation
(`DiffusionPolicy.noise_scale`: sigma = sqrt((1 - abar) / abar) for DDIM). The TCP after
the executed steps depends on a chunk only through the sum of its executed joint
velocities, so two displacements of the TCP after those steps, from the same joints q at
the re-plan, say what happened to the draw:

    d_eps = TCP(q + dt sum(a + n)) - TCP(q + dt sum(a))   n: the draw left in, in rad/s
    d_r   = TCP(q + dt sum(r)) - TCP(q + dt sum(a))       r: the refined chunk

d_r is what `evaluation.fidelity` measures (|d_r| in mm). A prior that can tell the draw
from the motion removes it, and d_r does not follow d_eps; a prior that cannot keeps it.
Per noise level, over every refinement (chunks x seeds):

- `kept_fraction`: beta = sum <d_r, d_eps> / sum |d_eps|^2, the least-squares share of
  the draw's displacement that is still in the refined chunk's (1: all of it, 0: none);
- `kept_mm`, `rest_mm`: medians of |beta d_eps| and |d_r - beta d_eps|;
- `pull_mm`, `draw_mm`: with several seeds per chunk, medians of the mean of d_r over
  the chunk's seeds (what the draws share: where the prior puts the chunk) and of each
  d_r minus that mean (the draw's own part). With 4 seeds the mean still holds half of
  the draw part's spread (1 / sqrt(4)), so `pull_mm` is an upper bound;
- `pull_rms_mm`, `draw_rms_mm`: the same two parts as root mean squares with that bias
  taken out (J seeds: draw variance = mean |d_r - mean|^2 J / (J - 1), pull^2 = mean
  |mean|^2 - draw variance / J), so pull_rms^2 + draw_rms^2 = deviation_rms^2 exactly.

Pure numpy/torch over `FidelityChunks`: no simulator. Only an in-process policy (the
draw is passed to it explicitly, `refine(..., noise=)`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Mapping, Sequence

import numpy as np

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.evaluation.fidelity import (
    FidelityChunks,
    refine_chunks,
    tcp_displacement,
)
from demodiffusion_core.policy.policy import DiffusionPolicy
from demodiffusion_core.robot.model import PandaModel

#: Levels where a chunk is noised and kept in part (k = 1 does not use it).
LEVELS: tuple[float, ...] = (0.1, 0.2, 0.4)


@dataclass(frozen=True)
class NoiseKept:
    """The parts of refinement's TCP displacement at one noise level (millimetres).

    Attributes:
        noise_level: k.
        sigma: the draw's scale at k, in normalized units (`DiffusionPolicy.noise_scale`).
        deviation_mm: median |d_r| (`evaluation.fidelity`'s median for the same draws).
        noise_mm: median |d_eps|, the draw's own displacement if nothing removed it.
        kept_fraction: beta, the share of d_eps still in d_r (least squares).
        kept_mm, rest_mm: medians of |beta d_eps| and |d_r - beta d_eps|.
        pull_mm, draw_mm: medians of the per-chunk mean of d_r over its seeds and of
            what is left of each d_r around it (with one seed per chunk the pull is
            d_r itself and the draw part 0).
        deviation_rms_mm, pull_rms_mm, draw_rms_mm: root mean squares of |d_r|, of the
            pull and of the draw part, bias-corrected (NaN with one seed per chunk).
        per_task_kept_fraction: task name -> beta over that task's refinements.
    """

    noise_level: float
    sigma: float
    deviation_mm: float
    noise_mm: float
    kept_fraction: float
    kept_mm: float
    rest_mm: float
    pull_mm: float
    draw_mm: float
    deviation_rms_mm: float
    pull_rms_mm: float
    draw_rms_mm: float
    per_task_kept_fraction: Mapping[str, float]


def kept_fraction(d_r: np.ndarray, d_eps: np.ndarray) -> float:
    """beta = sum <d_r, d_eps> / sum |d_eps|^2 over (N, 3) displacements."""
    d_r, d_eps = np.asarray(d_r, dtype=np.float64), np.asarray(d_eps, dtype=np.float64)
    if d_r.shape != d_eps.shape or d_r.ndim != 2 or len(d_r) == 0:
        raise ValidationError(f"displacements: shapes {d_r.shape} and {d_eps.shape}, expected two equal (N >= 1, 3)")
    denominator = float(np.sum(d_eps * d_eps))
    if denominator == 0.0:
        raise ValidationError("d_eps: all zero, expected a draw that moves the TCP (a noise level k > 0)")
    return float(np.sum(d_r * d_eps) / denominator)


def measure_noise_kept(policy: DiffusionPolicy, chunks: FidelityChunks, noise_level: float, *, seeds: int = 4,
                       open_loop: int = 8, batch: int = 256, seed: int = 0,
                       model: PandaModel | None = None) -> NoiseKept:
    """Refine every chunk `seeds` times at `noise_level` with explicit draws, and take the
    TCP displacement apart (module docstring). `evaluation.fidelity.refine_chunks` makes
    the refinements for both this and `measure_level`, so `deviation_mm` equals that
    median for the same arguments."""
    sigma = policy.noise_scale(noise_level)
    if not 0.0 < sigma < np.inf:
        raise ValidationError(f"noise_level: {noise_level}, expected 0 < round(S k) < S, where the chunk is noised "
                              "and used (levels like 0.1, 0.2, 0.4)")
    if seeds < 1:
        raise ValidationError(f"seeds: {seeds}, expected at least 1")
    model = model or PandaModel()
    r = refine_chunks(policy, chunks, noise_level, seeds=seeds, batch=batch, seed=seed, keep_noise=True)
    M, idx = len(chunks), r.index
    left_in = policy.denormalize_actions(policy.normalize_actions(chunks.expert[idx]) + sigma * r.noise)
    d_r = tcp_displacement(model, chunks, idx, r.refined, open_loop)
    d_eps = tcp_displacement(model, chunks, idx, left_in, open_loop)
    beta = kept_fraction(d_r, d_eps)
    pull = d_r.reshape(M, seeds, 3).mean(axis=1)
    draw = d_r - np.repeat(pull, seeds, axis=0)
    mean_sq = float(np.mean(np.sum(d_r * d_r, axis=-1)))
    if seeds > 1:
        draw_var = float(np.mean(np.sum(draw * draw, axis=-1))) * seeds / (seeds - 1)
        pull_sq = mean_sq - draw_var
    else:
        draw_var = pull_sq = float("nan")
    tasks = np.asarray(chunks.tasks)[idx]
    per_task = {t: kept_fraction(d_r[tasks == t], d_eps[tasks == t]) for t in sorted(set(chunks.tasks))}

    def median_mm(v: np.ndarray) -> float:
        return float(1000.0 * np.median(np.linalg.norm(v, axis=-1)))

    return NoiseKept(float(noise_level), float(sigma), median_mm(d_r), median_mm(d_eps), beta, median_mm(beta * d_eps),
                     median_mm(d_r - beta * d_eps), median_mm(pull), median_mm(draw), 1000.0 * np.sqrt(mean_sq),
                     1000.0 * float(np.sqrt(np.maximum(pull_sq, 0.0))), 1000.0 * float(np.sqrt(draw_var)), per_task)


def noise_kept_json(results: Sequence[NoiseKept]) -> dict:
    """{"<k>": {field: value}} for a JSON file, levels as fidelity's keys ("0.2")."""
    return {f"{r.noise_level:.1f}": {k: v for k, v in asdict(r).items() if k != "noise_level"} for r in results}
