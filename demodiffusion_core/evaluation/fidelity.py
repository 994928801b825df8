"""Refinement fidelity: how far refinement moves a chunk that was already right.

A good prior keeps any plausible robot chunk nearly fixed at a low noise level; that
is what lets a human demonstration through. This measures it on expert episodes:

1. at every re-plan point t = 0, open_loop, 2 open_loop, ... of an expert episode,
   the expert's own chunk a = actions[t : t + H] (past the end: hold still, as in
   training) is refined at noise level k, conditioned on the episode's observations
   up to t and its prompt, with `seeds` independent noise draws per chunk;
2. the first `open_loop` joint velocities of the refined and of the expert chunk are
   integrated from q_t (q += v dt at the control rate), and the TCP is taken by FK;
3. the deviation is the distance between the two TCP positions after the
   `open_loop` steps (mm), and the gripper flip fraction the share of those
   actions whose binarized gripper command (closed at >= 0.5, as the executor sends
   it) differs from the expert's.

Pure numpy/torch over episode arrays: no simulator. The episodes come from
`demodiffusion_core.sim` (expert runs in held-out scenes) or a dataset folder.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
import torch

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.data import action_chunks
from demodiffusion_core.policy.features import history, observation_vector
from demodiffusion_core.policy.policy import GRIPPER, DiffusionPolicy
from demodiffusion_core.refine import refine
from demodiffusion_core.robot.model import PandaModel

#: The noise levels `bench fidelity` reports (1.0 = the base policy).
LEVELS: tuple[float, ...] = (0.1, 0.2, 0.4, 1.0)
#: Closed where the command is at least this (the executor's binarization).
CLOSE_AT = 0.5


@dataclass(frozen=True, eq=False)
class FidelityChunks:
    """Every re-plan chunk of a set of expert episodes.

    Attributes:
        obs: (M, n_obs, 28) observation features at the re-plan.
        prompts: M prompts.
        expert: (M, H, 8) the expert's chunk (DROID actions).
        q: (M, 7) joints at the re-plan, rad.
        dt: control period, s.
        tasks: M task names (for per-task breakdowns).
        demonstrator: who made the chunks ("expert", or "person" for a retargeted
            demo's), what refinement tells a prior conditioned on it (`refine`).
    """

    obs: np.ndarray
    prompts: tuple[str, ...]
    expert: np.ndarray
    q: np.ndarray
    dt: float
    tasks: tuple[str, ...]
    demonstrator: str = "expert"

    def __len__(self) -> int:
        return len(self.obs)


@dataclass(frozen=True)
class LevelFidelity:
    """Deviation statistics at one noise level.

    Attributes:
        noise_level: k.
        median_mm, p90_mm: TCP deviation after the open-loop steps, millimetres.
        gripper_flip_fraction: share of executed actions whose gripper flips.
        per_task_median_mm: task name -> median deviation, mm.
    """

    noise_level: float
    median_mm: float
    p90_mm: float
    gripper_flip_fraction: float
    per_task_median_mm: Mapping[str, float]


def chunks_from_episodes(episodes: Sequence[Mapping[str, np.ndarray]], horizon: int, n_obs_steps: int,
                         open_loop: int) -> FidelityChunks:
    """Re-plan chunks of episodes given as arrays (the dataset's episode keys: q,
    gripper_opening, tcp_pose, object_state, actions, prompt, task, rate_hz)."""
    if not episodes:
        raise ValidationError("episodes: none given, expected at least one expert episode")
    obs, prompts, expert, q, tasks, rates = [], [], [], [], [], set()
    for ep in episodes:
        frames = observation_vector(ep["q"], ep["gripper_opening"], ep["tcp_pose"], ep["object_state"])
        actions = np.asarray(ep["actions"], dtype=np.float64)
        chunks = action_chunks(actions, horizon)
        rates.add(float(ep["rate_hz"]))
        for t in range(0, len(actions) - 1, open_loop):
            obs.append(history(frames, t, n_obs_steps))
            expert.append(chunks[t])
            q.append(np.asarray(ep["q"][t], dtype=np.float64))
            prompts.append(str(ep["prompt"]))
            tasks.append(str(ep["task"]))
    if len(rates) != 1:
        raise ValidationError(f"episodes: control rates {sorted(rates)}, expected one rate")
    return FidelityChunks(np.stack(obs), tuple(prompts), np.stack(expert), np.stack(q), 1.0 / rates.pop(), tuple(tasks))


def tcp_after(model: PandaModel, q: np.ndarray, velocities: np.ndarray, dt: float) -> np.ndarray:
    """(M, 3) TCP positions after integrating (M, n, 7) joint velocities from (M, 7) q."""
    q_end = q + dt * velocities.sum(axis=1)
    return model.fk(q_end)[:, :3, 3]


@dataclass(frozen=True, eq=False)
class Refinements:
    """Every chunk of a `FidelityChunks` refined `seeds` times at one noise level.

    Attributes:
        index: (N,) the chunk each refinement is of (N = chunks x seeds, each chunk's
            seeds together).
        refined: (N, H, 8) the refined chunks (DROID actions).
        noise: (N, H, 8) the standard-normal draw of each, when asked for
            (`refine_chunks(keep_noise=True)`), else None.
    """

    index: np.ndarray
    refined: np.ndarray
    noise: np.ndarray | None = None


def refine_chunks(policy: DiffusionPolicy, chunks: FidelityChunks, noise_level: float, *, seeds: int = 4,
                  batch: int = 256, seed: int = 0, draws: int = 1, keep_noise: bool = False) -> Refinements:
    """Refine every chunk `seeds` times at `noise_level` (each the mean of `draws` noise
    draws, `refine`), batch by batch from one generator seeded with `seed`.
    keep_noise: draw each batch's eps from that generator here and hand it to `refine`
    (the same numbers `refine` draws itself; `draws` 1 only), and return it."""
    if keep_noise and draws != 1:
        raise ValidationError(f"keep_noise: with draws {draws}, expected draws 1 (one eps per refinement)")
    generator = torch.Generator().manual_seed(seed)
    index = np.repeat(np.arange(len(chunks)), seeds)
    shape = chunks.expert.shape[1:]
    refined = np.empty((len(index), *shape))
    noise = np.empty((len(index), *shape)) if keep_noise else None
    step = max(1, batch // draws)
    for start in range(0, len(index), step):
        sel = index[start : start + step]
        eps = None
        if noise is not None:
            eps = torch.randn((len(sel), *shape), generator=generator).double().numpy()
            noise[start : start + len(sel)] = eps
        refined[start : start + len(sel)] = refine(policy, chunks.obs[sel], [chunks.prompts[i] for i in sel],
                                                   chunks.expert[sel], noise_level, generator, chunks.demonstrator,
                                                   draws=draws, noise=eps)
    return Refinements(index, refined, noise)


def tcp_displacement(model: PandaModel, chunks: FidelityChunks, index: np.ndarray, actions: np.ndarray,
                     open_loop: int) -> np.ndarray:
    """(N, 3) metres: the TCP after the first `open_loop` joint velocities of (N, H, 8)
    `actions`, each integrated from the q of chunk `index[i]`, minus the TCP after that
    chunk's own (expert) velocities."""
    n = open_loop
    reference = tcp_after(model, chunks.q, chunks.expert[:, :n, :GRIPPER], chunks.dt)
    return tcp_after(model, chunks.q[index], actions[:, :n, :GRIPPER], chunks.dt) - reference[index]


def measure_level(policy: DiffusionPolicy, chunks: FidelityChunks, noise_level: float, *, seeds: int = 4,
                  open_loop: int = 8, batch: int = 256, seed: int = 0, model: PandaModel | None = None,
                  draws: int = 1) -> LevelFidelity:
    """Refine every chunk `seeds` times at `noise_level` (each the mean of `draws` noise
    draws, `refine`) and compare with the expert."""
    model = model or PandaModel()
    r = refine_chunks(policy, chunks, noise_level, seeds=seeds, batch=batch, seed=seed, draws=draws)
    idx, refined, n = r.index, r.refined, open_loop
    deviation = 1000.0 * np.linalg.norm(tcp_displacement(model, chunks, idx, refined, n), axis=-1)
    flips = (refined[:, :n, GRIPPER] >= CLOSE_AT) != (chunks.expert[idx, :n, GRIPPER] >= CLOSE_AT)
    tasks = np.asarray(chunks.tasks)[idx]
    per_task = {t: float(np.median(deviation[tasks == t])) for t in sorted(set(chunks.tasks))}
    return LevelFidelity(float(noise_level), float(np.median(deviation)), float(np.percentile(deviation, 90)),
                         float(flips.mean()), per_task)


def measure_fidelity(policy: DiffusionPolicy, chunks: FidelityChunks, levels: Sequence[float] = LEVELS, *,
                     seeds: int = 4, open_loop: int = 8, seed: int = 0, draws: int = 1,
                     progress: Callable[[float], None] | None = None) -> dict:
    """The `bench fidelity` JSON object (without "episodes"): deviations and flips per level;
    `draws` noise draws are averaged per refinement (`refine`), `seeds` refinements per chunk."""
    start = time.perf_counter()
    model = PandaModel()
    out: dict = {"tcp_deviation_mm": {}, "gripper_flip_fraction": {}, "per_task_median_mm": {}}
    for k in levels:
        r = measure_level(policy, chunks, k, seeds=seeds, open_loop=open_loop, seed=seed, model=model, draws=draws)
        key = f"{k:.1f}"
        out["tcp_deviation_mm"][key] = {"median": r.median_mm, "p90": r.p90_mm}
        out["gripper_flip_fraction"][key] = r.gripper_flip_fraction
        out["per_task_median_mm"][key] = dict(r.per_task_median_mm)
        if progress:
            progress(k)
    out["chunks"] = len(chunks)
    out["seeds_per_chunk"] = seeds
    out["draws"] = draws
    out["seconds"] = time.perf_counter() - start
    return out
