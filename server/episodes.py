"""Teleop episodes: the store behind `/api/episodes` and the studio's episodes panel.

Layout under the data folder:

    episodes/<id>/episode.json    what the episode is, its state, label and trim
    episodes/<id>/episode.mcap    the log (rollout schemas), streamed while recording
    episodes/<id>/episode.npz     every recorded step (robot dataset format), rewritten
                                  every 2 s while recording and at the end
    episodes/<id>/dataset.npz     the trimmed, labelled episode (only when labelled "success")
    episodes/manifest.json        the dataset manifest listing every dataset.npz

so `episodes/` is itself a dataset folder that `policy.data.load_windows` and
`demodiffusion train --data recordings/episodes` read: the operator's successful
episodes, trimmed as the operator set. Every file is written atomically; the
manifest is rewritten after each label, trim or delete. An episode is "recording"
while its session runs; one found "recording" at service start (a crash) becomes
"interrupted" and keeps every step saved before it (its MCAP reads up to its last
chunk), so closing the browser or killing the server loses at most the last 2 s.
"""
from __future__ import annotations

import shutil
import threading
import uuid
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.teleop.episode import save_arrays, trimmed, write_manifest
from demodiffusion_core.teleop.recorder import ARRAYS_NAME, MCAP_NAME
from server.errors import ConflictError, NotFoundError
from server.storage import check_id, now_iso, read_json, write_json

EPISODES_DIR = "episodes"
META_NAME = "episode.json"
DATASET_NAME = "dataset.npz"
ID_PREFIX = "epi"

EpisodeState = Literal["recording", "finished", "interrupted", "failed"]


class EpisodeTrim(BaseModel):
    """Steps dropped at each end of the episode (non-destructive: the recording stays whole)."""

    model_config = ConfigDict(extra="forbid")
    start: int = Field(0, ge=0, description="steps dropped at the beginning")
    end: int = Field(0, ge=0, description="steps dropped at the end")


class EpisodePatch(BaseModel):
    """PATCH /api/episodes/{id}: the operator's label and/or trim."""

    model_config = ConfigDict(extra="forbid")
    label: Literal["success", "failure"] | None = Field(None, description="the operator's verdict")
    trim: EpisodeTrim | None = None


class EpisodeInfo(BaseModel):
    id: str
    session_id: str
    mode: str
    robot: str
    task: str
    prompt: str
    noise_level: float
    state: EpisodeState
    created_at: str
    finished_at: str | None = None
    steps: int = 0
    seconds: float = 0.0
    sim_success: bool | None = Field(None, description="the simulator's task check at the end (None on a real robot)")
    label: Literal["success", "failure"] | None = None
    trim: EpisodeTrim = Field(default_factory=EpisodeTrim)
    in_dataset: bool = Field(False, description="listed in episodes/manifest.json (labelled success)")
    mcap_bytes: int = 0
    error: str | None = None


class EpisodeStore:
    """See the module docstring. Thread-safe."""

    def __init__(self, data_dir: Path) -> None:
        self.root = Path(data_dir).expanduser().resolve() / EPISODES_DIR
        self._lock = threading.RLock()

    @property
    def dataset_dir(self) -> Path:
        """The dataset folder (`load_windows` / `demodiffusion train --data` read it)."""
        return self.root

    def open(self) -> None:
        """Create the folder; episodes left "recording" by a crash become "interrupted"."""
        with self._lock:
            self.root.mkdir(parents=True, exist_ok=True)
            for meta in self._all():
                if meta["state"] == "recording":
                    steps = self._saved_steps(meta["id"])
                    self._write(meta | {"state": "interrupted", "steps": steps, "finished_at": now_iso(),
                                        "error": "the server stopped while recording; steps saved before it are kept"})

    # ------------------------------------------------------------------ recording side

    def create(self, *, session_id: str, mode: str, robot: str, task: str, prompt: str, noise_level: float) -> tuple[str, Path]:
        """A new "recording" episode: (id, folder to record into)."""
        episode_id = f"{ID_PREFIX}-{uuid.uuid4().hex[:12]}"
        info = EpisodeInfo(id=episode_id, session_id=session_id, mode=mode, robot=robot, task=task, prompt=prompt,
                           noise_level=noise_level, state="recording", created_at=now_iso())
        with self._lock:
            folder = self.root / episode_id
            folder.mkdir(parents=True)
            self._write(info.model_dump())
        return episode_id, folder

    def finished(self, episode_id: str, *, state: EpisodeState, steps: int, seconds: float,
                 sim_success: bool | None, error: str | None = None) -> EpisodeInfo:
        with self._lock:
            meta = self._meta(episode_id)
            self._write(meta | {"state": state, "steps": steps, "seconds": seconds, "sim_success": sim_success,
                                "finished_at": now_iso(), "error": error})
            return self.get(episode_id)

    # ------------------------------------------------------------------ API side

    def list(self) -> list[EpisodeInfo]:
        with self._lock:
            return [self._info(m) for m in sorted(self._all(), key=lambda m: m["created_at"], reverse=True)]

    def get(self, episode_id: str) -> EpisodeInfo:
        with self._lock:
            return self._info(self._meta(episode_id))

    def patch(self, episode_id: str, patch: EpisodePatch) -> EpisodeInfo:
        """Set the label and/or trim; the dataset entry and manifest follow."""
        patch = EpisodePatch.model_validate(patch)
        with self._lock:
            meta = self._meta(episode_id)
            if meta["state"] == "recording":
                raise ConflictError(f"episode {episode_id} is still recording; stop its teleop session "
                                    f"({meta['session_id']}) first")
            if patch.label is not None:
                meta["label"] = patch.label
            if patch.trim is not None:
                steps = self._saved_steps(episode_id)
                if steps - patch.trim.start - patch.trim.end < 2:
                    raise ValidationError(f"trim start {patch.trim.start} + end {patch.trim.end} of {steps} steps leaves "
                                          f"{max(steps - patch.trim.start - patch.trim.end, 0)}; expected at least 2 steps")
                meta["trim"] = patch.trim.model_dump()
            self._write(meta)
            self._rebuild_dataset()
            return self.get(episode_id)

    def delete(self, episode_id: str) -> None:
        with self._lock:
            meta = self._meta(episode_id)
            if meta["state"] == "recording":
                raise ConflictError(f"episode {episode_id} is still recording; stop its teleop session first")
            shutil.rmtree(self.root / episode_id)
            self._rebuild_dataset()

    def mcap_path(self, episode_id: str) -> Path:
        with self._lock:
            self._meta(episode_id)
            path = self.root / episode_id / MCAP_NAME
        if not path.is_file():
            raise NotFoundError(f"episode {episode_id} has no MCAP log")
        return path

    def arrays(self, episode_id: str, *, trim: bool = True) -> dict[str, np.ndarray]:
        """The episode's dataset arrays (trimmed as set, unless trim=False)."""
        with self._lock:
            meta = self._meta(episode_id)
            path = self.root / episode_id / ARRAYS_NAME
            if not path.is_file():
                raise NotFoundError(f"episode {episode_id} has no recorded steps yet")
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        if not trim:
            return arrays
        t = meta.get("trim") or {}
        return trimmed(arrays, int(t.get("start", 0)), int(t.get("end", 0)), meta.get("label") or "")

    # ------------------------------------------------------------------ internals

    def _rebuild_dataset(self) -> None:
        entries, excluded = [], []
        for meta in sorted(self._all(), key=lambda m: m["created_at"]):
            folder = self.root / meta["id"]
            target = folder / DATASET_NAME
            if meta.get("label") != "success" or meta["state"] == "recording":
                target.unlink(missing_ok=True)
                excluded.append({"id": meta["id"], "why": f"label {meta.get('label')!r} (only 'success' is trained on)"
                                 if meta["state"] != "recording" else "still recording"})
                continue
            try:
                arrays = self.arrays(meta["id"])
            except (NotFoundError, ValidationError) as exc:
                target.unlink(missing_ok=True)
                excluded.append({"id": meta["id"], "why": str(exc)})
                continue
            save_arrays(target, arrays)
            entries.append({"file": f"{meta['id']}/{DATASET_NAME}", "id": meta["id"], "task": meta["task"],
                            "mode": meta["mode"], "steps": int(len(arrays["actions"])), "label": "success"})
        write_manifest(self.root, entries, excluded)

    def _all(self) -> list[dict]:
        if not self.root.is_dir():
            return []
        out = []
        for path in self.root.glob(f"{ID_PREFIX}-*/{META_NAME}"):
            try:
                out.append(read_json(path))
            except (OSError, ValueError):
                continue  # a folder being deleted
        return out

    def _meta(self, episode_id: str) -> dict:
        check_id(episode_id, "episode id")
        path = self.root / episode_id / META_NAME
        if not path.is_file():
            raise NotFoundError(f"episode {episode_id} does not exist")
        return read_json(path)

    def _write(self, meta: dict) -> None:
        write_json(self.root / meta["id"] / META_NAME, meta)

    def _saved_steps(self, episode_id: str) -> int:
        path = self.root / episode_id / ARRAYS_NAME
        if not path.is_file():
            return 0
        with np.load(path, allow_pickle=False) as z:
            return int(len(z["actions"]))

    def _info(self, meta: dict) -> EpisodeInfo:
        mcap = self.root / meta["id"] / MCAP_NAME
        in_dataset = (self.root / meta["id"] / DATASET_NAME).is_file()
        return EpisodeInfo.model_validate(meta | {"mcap_bytes": mcap.stat().st_size if mcap.exists() else 0,
                                                  "in_dataset": in_dataset})
