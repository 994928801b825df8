"""Training windows from the simulated robot dataset (`demodiffusion_core.sim.dataset`).

Each control step t of each episode gives one sample: the observation features of
steps t - n_obs + 1 .. t (the first repeated before the start), and the action chunk
t .. t + H - 1. Past the end the chunk holds still: zero joint velocities, the last
gripper command. The prompt is kept as an index into the dataset's prompt list, and
who made the episode's actions as an index into `DEMONSTRATORS` (from the folder's
manifest, `generation.demonstrator`; "expert" where it names none, e.g. teleoperation).
"""
from __future__ import annotations

import hashlib
import json
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from demodiffusion_core.errors import DemoFormatError
from demodiffusion_core.policy.config import DEMONSTRATORS
from demodiffusion_core.policy.features import history, observation_vector


@dataclass(frozen=True, eq=False)
class TrainingWindows:
    """Attributes:
    obs: (M, n_obs, 28) float64; actions: (M, H, 8) float64; prompt_index: (M,) int;
    prompts: the distinct prompts; dataset_hash: sha256 of the episode files;
    tasks: the distinct task names of the episodes (sorted);
    demonstrator_index: (M,) int index into `DEMONSTRATORS`.
    """

    obs: np.ndarray
    actions: np.ndarray
    prompt_index: np.ndarray
    prompts: tuple[str, ...]
    dataset_hash: str
    tasks: tuple[str, ...]
    demonstrator_index: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)


def episode_files(data_dir: Path) -> list[Path]:
    data_dir = Path(data_dir)
    manifest = data_dir / "manifest.json"
    if not manifest.is_file():
        raise DemoFormatError(f"{data_dir}: no manifest.json; expected a folder written by `demodiffusion sim dataset`")
    entries = json.loads(manifest.read_text()).get("episodes", [])
    files = [data_dir / e["file"] for e in entries]  # paths relative to the dataset folder
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise DemoFormatError(f"{data_dir}: manifest lists missing episode files, e.g. {missing[0]}")
    if not files:
        raise DemoFormatError(f"{data_dir}: the manifest lists no episodes")
    return sorted(files)


def action_chunks(actions: np.ndarray, horizon: int) -> np.ndarray:
    """(N, H, 8) chunks starting at every step, holding still past the end."""
    hold = np.zeros((horizon, actions.shape[1]))
    hold[:, -1] = actions[-1, -1]
    padded = np.concatenate([actions, hold])
    idx = np.arange(len(actions))[:, None] + np.arange(horizon)[None]
    return padded[idx]


def dataset_demonstrator(data_dir: Path) -> str:
    """Who made the actions of a dataset folder's episodes, from its manifest."""
    generation = json.loads((Path(data_dir) / "manifest.json").read_text()).get("generation") or {}
    who = generation.get("demonstrator", DEMONSTRATORS[0])
    if who not in DEMONSTRATORS:
        raise DemoFormatError(f"{data_dir}: manifest names demonstrator {who!r}, expected one of {', '.join(DEMONSTRATORS)}")
    return who


def _dirs(data_dirs: str | Path | Sequence[str | Path]) -> list[Path]:
    return [Path(data_dirs)] if isinstance(data_dirs, (str, os.PathLike)) else [Path(d) for d in data_dirs]


def dataset_files(data_dirs: str | Path | Sequence[str | Path]) -> list[Path]:
    """The episode files of one dataset folder, or of several in the order given
    (each folder's files sorted), e.g. a scripted expert's and a person's datasets of
    the same tasks. A folder named twice is an error: its episodes would count double."""
    dirs = _dirs(data_dirs)
    if not dirs:
        raise DemoFormatError("data: no dataset folder given, expected at least one")
    seen = Counter(d.resolve() for d in dirs)
    twice = sorted({str(d) for d in dirs if seen[d.resolve()] > 1})
    if twice:
        raise DemoFormatError(f"data: {', '.join(twice)} named more than once, expected each dataset folder once")
    return [f for d in dirs for f in episode_files(d)]


def load_windows(data_dir: str | Path | Sequence[str | Path], horizon: int, n_obs_steps: int) -> TrainingWindows:
    """All training windows of a dataset folder (or of several: `dataset_files`).

    With one folder the windows and `dataset_hash` are those of that folder alone."""
    files = dataset_files(data_dir)
    who = {f: DEMONSTRATORS.index(dataset_demonstrator(d)) for d in _dirs(data_dir) for f in episode_files(d)}
    digest = hashlib.sha256()
    obs, acts, pidx, didx, prompts, tasks = [], [], [], [], [], set()
    for f in files:
        digest.update(f.read_bytes())
        with np.load(f, allow_pickle=False) as z:
            frames = observation_vector(z["q"], z["gripper_opening"], z["tcp_pose"], z["object_state"])
            prompt = str(z["prompt"])
            tasks.add(str(z["task"]))
            actions = np.asarray(z["actions"], dtype=np.float64)
        if prompt not in prompts:
            prompts.append(prompt)
        obs.append(np.stack([history(frames, t, n_obs_steps) for t in range(len(frames))]))
        acts.append(action_chunks(actions, horizon))
        pidx.append(np.full(len(frames), prompts.index(prompt)))
        didx.append(np.full(len(frames), who[f]))
    return TrainingWindows(np.concatenate(obs), np.concatenate(acts), np.concatenate(pidx), tuple(prompts), digest.hexdigest(),
                           tuple(sorted(tasks)), np.concatenate(didx))
