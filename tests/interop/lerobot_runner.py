"""LeRobot's own dataset code on our files; executed inside LeRobot's environment.

LeRobot cannot live in the project's .venv (DESIGN.md section 7), so
`tests/interop/test_lerobot_compat.py` runs this file with the Python of the environment
`lerobot_env.py` makes (`python -m tests.interop.lerobot_env` prints its path):

    $LEROBOT_ENV/bin/python tests/interop/lerobot_runner.py read DATASET OUT.npz
        LeRobotDataset(root=DATASET, video_backend="pyav"): every frame's features, its
        task string, and the decoded camera frames, saved for comparison.
    $LEROBOT_ENV/bin/python tests/interop/lerobot_runner.py write DATASET SPEC.npz
        LeRobotDataset.create + add_frame + save_episode + finalize: the episodes of
        SPEC.npz written by LeRobot's writer (our importer then reads them).

This file imports nothing from the project. Nothing touches the network: `root` is local.
"""
from __future__ import annotations

import json
import sys

import numpy as np


def _dataset(root: str):
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset  # lerobot
    except ImportError:
        from ledataset.datasets.lerobot_dataset import (
            LeRobotDataset,  # lerobot-dataset (standalone)
        )
    return LeRobotDataset


def read(root: str, out: str) -> int:
    LeRobotDataset = _dataset(root)
    ds = LeRobotDataset("local/demodiffusion-export", root=root, video_backend="pyav")
    video_keys = list(ds.meta.video_keys)
    keys = [k for k, f in ds.meta.features.items() if f["dtype"] not in ("video", "image")]
    values: dict[str, list] = {k: [] for k in keys}
    images: dict[str, list] = {k: [] for k in video_keys}
    tasks = []
    for i in range(len(ds)):
        item = ds[i]
        for k in keys:
            values[k].append(np.asarray(item[k]))
        for k in video_keys:  # (C, H, W) float in [0, 1] -> (H, W, C) uint8
            images[k].append(np.round(np.asarray(item[k]).transpose(1, 2, 0) * 255).astype(np.uint8))
        tasks.append(item["task"])
    arrays = {f"value/{k}": np.stack(v) for k, v in values.items()}
    arrays.update({f"image/{k}": np.stack(v) for k, v in images.items() if v})
    arrays["tasks"] = np.array(tasks)
    arrays["meta"] = np.array(json.dumps({"fps": ds.meta.fps, "robot_type": ds.meta.robot_type,
                                          "total_episodes": ds.meta.total_episodes, "num_frames": len(ds),
                                          "video_keys": video_keys}))
    np.savez(out, **arrays)
    return 0


def write(root: str, spec_path: str) -> int:
    LeRobotDataset = _dataset(root)
    spec = np.load(spec_path)
    features = json.loads(str(spec["features"]))
    for f in features.values():
        f["shape"] = tuple(f["shape"])
    ds = LeRobotDataset.create("local/lerobot-made", fps=int(spec["fps"]), root=root, robot_type=str(spec["robot_type"]),
                               features=features, use_videos=False)
    keys = list(features)
    for e, length in enumerate(spec["lengths"]):
        for t in range(int(length)):
            frame = {k: spec[f"{k}/{e}"][t].astype(np.float32) for k in keys}
            frame["task"] = str(spec["prompts"][e])
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return 0


def main(argv: list[str]) -> int:
    if len(argv) != 3 or argv[0] not in ("read", "write"):
        print(__doc__, file=sys.stderr)
        return 2
    return read(argv[1], argv[2]) if argv[0] == "read" else write(argv[1], argv[2])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
