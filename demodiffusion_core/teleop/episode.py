"""Teleop episodes in the robot dataset format (docs/dataset.md), so they train a policy.

A teleop episode's arrays have the keys of a simulated expert episode (format_version
1): per control step the observation before the action (q, dq, gripper_opening,
tcp_pose, object_state), the action sent as the label (`actions`) and as executed
(`executed_actions`, the same: the operator's command is the demonstration),
timestamps, and the scalars (rate_hz, task, prompt, seed = -1, layout JSON,
distractors, action_noise_std = 0). Three extra scalars say where it came from:
`source` = "teleop", `mode` ("gizmo" / "hand") and `label` ("success", "failure" or
"" while unlabelled).

`trimmed(arrays, start, end)` drops `start` steps at the beginning and `end` at the
end; `write_manifest(folder, entries)` writes the `manifest.json` that
`policy.data.load_windows` reads, listing the episodes it is given.
"""
from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path
from typing import Sequence

import numpy as np

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.errors import ValidationError

#: The dataset format this writes (the simulated dataset's, docs/dataset.md).
DATASET_FORMAT = "demodiffusion-sim-dataset"
DATASET_FORMAT_VERSION = 1
MANIFEST = "manifest.json"
LABELS = ("success", "failure")
_PER_STEP = ("q", "dq", "gripper_opening", "tcp_pose", "object_state", "actions", "executed_actions", "timestamps")


def episode_arrays(steps: dict[str, list], *, rate_hz: float, task: str, prompt: str, layout_json: str, mode: str,
                   label: str = "") -> dict[str, np.ndarray]:
    """The `.npz` contents from per-step lists (keys: q, dq, gripper_opening, tcp_pose,
    object_state, actions, timestamps; see the module docstring)."""
    n = len(steps["actions"])
    shapes = {"q": (7,), "dq": (7,), "gripper_opening": (), "tcp_pose": (4, 4), "object_state": (11,),
              "actions": (8,), "timestamps": ()}
    out: dict[str, np.ndarray] = {}
    for key, shape in shapes.items():
        values = steps[key]
        out[key] = np.asarray(values, dtype=np.float64).reshape((n,) + shape) if n else np.zeros((0,) + shape)
    out["executed_actions"] = out["actions"].copy()
    out.update({
        "rate_hz": np.float64(rate_hz), "task": np.str_(task), "prompt": np.str_(prompt), "seed": np.int64(-1),
        "layout": np.str_(layout_json), "distractors": np.int64(0), "action_noise_std": np.float64(0.0),
        "format_version": np.int64(DATASET_FORMAT_VERSION), "source": np.str_("teleop"), "mode": np.str_(mode),
        "label": np.str_(label),
    })
    return out


def trimmed(arrays: dict[str, np.ndarray], start: int, end: int, label: str | None = None) -> dict[str, np.ndarray]:
    """The arrays without the first `start` and last `end` steps (at least 2 remain)."""
    n = len(arrays["actions"])
    if start < 0 or end < 0 or n - start - end < 2:
        raise ValidationError(f"trim start {start} / end {end} of {n} steps: expected >= 0 each, leaving at least 2 steps")
    out = {k: (v[start:n - end] if k in _PER_STEP else v) for k, v in arrays.items()}
    if label is not None:
        out["label"] = np.str_(label)
    return out


def save_arrays(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write an episode `.npz` atomically (compressed, no pickles)."""
    return atomic_write(Path(path), lambda f: np.savez_compressed(f, **arrays))


def write_manifest(folder: Path, entries: Sequence[dict], excluded: Sequence[dict] = ()) -> Path:
    """The dataset manifest of `folder`: `entries` are {file (relative), task, steps, ...};
    `excluded` lists episodes left out and why."""
    text = json.dumps({
        "format": DATASET_FORMAT, "format_version": DATASET_FORMAT_VERSION,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "source": "teleop",
        "selection": "episodes the operator labelled 'success', trimmed as the operator set",
        "steps": int(sum(e["steps"] for e in entries)),
        "action": "7 joint velocities (rad/s) + gripper closing in [0, 1] (1 = closed), DROID convention",
        "episodes": list(entries), "excluded": list(excluded),
    }, indent=1).encode()
    return atomic_write(Path(folder) / MANIFEST, lambda f: f.write(text))
