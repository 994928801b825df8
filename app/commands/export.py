"""`demodiffusion export lerobot` and `demodiffusion import lerobot`: LeRobotDataset v3.0.

Export reads a dataset folder of docs/dataset.md (the simulated pre-training dataset and
the teleop episodes share it: manifest.json + episodes/*.npz); import writes one. The
format mapping is `demodiffusion_core/interop/lerobot.py`.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from app.output import emit
from demodiffusion_core.errors import DemoDiffusionError


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("export", help="export data in other tools' formats").add_subparsers(dest="export_format",
                                                                                                required=True)
    x = e.add_parser("lerobot", help="a dataset folder (sim dataset, teleop episodes) as a LeRobotDataset v3.0",
                     description="Write the episodes of a dataset folder (docs/dataset.md) as a LeRobotDataset v3.0: "
                     "state, velocity, TCP pose, object state, actions, prompts as tasks, fps 15.")
    x.add_argument("--data", required=True, type=Path, help="dataset folder with manifest.json")
    x.add_argument("--out", required=True, type=Path, help="new folder for the LeRobot dataset")
    x.add_argument("--videos", action="store_true", help="also write the policy cameras as videos: the episodes' "
                   "image_<camera> frames, or else rendered by replaying each episode in its recorded scene")
    x.add_argument("--robot-type", default="panda", help="info.json robot_type (default panda)")
    x.add_argument("--json", action="store_true", help="print one JSON object")
    x.set_defaults(func=run_export)

    i = sub.add_parser("import", help="import data from other tools' formats").add_subparsers(dest="import_format",
                                                                                                  required=True)
    y = i.add_parser("lerobot", help="a LeRobotDataset v3.0 as a dataset folder (policy training, docs/dataset.md)",
                     description="Read a LeRobotDataset v3.0 whose features map onto ours (observation.state = 7 joints "
                     "+ gripper opening, observation.environment_state (11), action (8)) and write a dataset folder "
                     "that `demodiffusion train --data` reads. Other datasets are refused with the missing features.")
    y.add_argument("dir", type=Path, help="the LeRobot dataset folder (meta/info.json)")
    y.add_argument("--out", required=True, type=Path, help="new dataset folder")
    y.add_argument("--json", action="store_true", help="print one JSON object")
    y.set_defaults(func=run_import)


def _episodes_of(data: Path, videos: bool):
    from demodiffusion_core.interop.lerobot import RobotEpisode
    from demodiffusion_core.policy.data import episode_files

    resolve_task = _task_resolver(data) if videos else None
    for path in episode_files(data):
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        images = {k[len("image_"):]: arrays[k] for k in arrays if k.startswith("image_")}
        if videos and not images:
            images = render_replay(arrays, resolve_task, path.name)
        extra = {k: str(arrays[k]) for k in ("task", "seed", "source", "mode", "label", "action_noise_std", "distractors")
                 if k in arrays}
        extra["file"] = path.name
        yield RobotEpisode(q=arrays["q"], dq=arrays["dq"], gripper_opening=arrays["gripper_opening"],
                           tcp_pose=arrays["tcp_pose"], object_state=arrays["object_state"], actions=arrays["actions"],
                           executed_actions=arrays["executed_actions"], timestamps=arrays["timestamps"],
                           prompt=str(arrays["prompt"]), task=str(arrays.get("task", "")),
                           images=images if videos else {}, extra=extra)


#: Policy cameras rendered by `--videos` for episodes without frames, and their size.
RENDER_SIZE = (320, 240)
#: Largest joint difference (rad) between a replay and the recorded episode.
REPLAY_TOLERANCE = 1e-9


def _task_resolver(data: Path):  # noqa: ANN202 - name -> Task
    """The tasks of a dataset folder by name, as its manifest's generation drew them."""
    from demodiffusion_core.sim.tasks import TASK_CLASSES, make_task

    manifest = json.loads((data / "manifest.json").read_text())
    gen = manifest.get("generation", {})
    family: dict = {}
    if manifest.get("family") == "generalist":
        from demodiffusion_core.sim.skills.family import training_family

        family = {t.name: t for t in training_family(int(gen["variants_per_skill"]), int(gen["family_seed"]))}

    def resolve(name: str):  # noqa: ANN202
        if name in family:
            return family[name]
        if name in TASK_CLASSES:
            return make_task(name)
        raise DemoDiffusionError(f"--videos: task {name!r} of this dataset cannot be rebuilt here (not a paper task nor "
                                 "in the manifest's generalist family); its camera frames cannot be rendered")

    return resolve


def render_replay(arrays: dict, resolve_task, name: str) -> dict[str, np.ndarray]:  # noqa: ANN001
    """The policy cameras of an episode without frames, rendered by replaying it: its scene
    (the recorded layout) from its first joints, its executed actions step by step, each
    frame taken before its step's action (like the observations). The simulation is
    deterministic; a replay whose joints leave the recording (another code version) is
    refused rather than exported with wrong images."""
    from demodiffusion_core.sim.scene import POLICY_CAMERAS
    from demodiffusion_core.sim.task import TaskEnv, layout_from_dict

    env = TaskEnv(resolve_task(str(arrays["task"])), layout_from_dict(json.loads(str(arrays["layout"]))))
    frames: dict[str, list] = {cam: [] for cam in POLICY_CAMERAS}
    try:
        obs = env.reset(arrays["q"][0])
        for t, action in enumerate(arrays["executed_actions"]):
            drift = float(np.max(np.abs(obs.robot.q - arrays["q"][t])))
            if drift > REPLAY_TOLERANCE:
                raise DemoDiffusionError(f"--videos: replaying {name} left the recording at step {t} (joints off by "
                                         f"{drift:.2e} rad): made by another code version; its frames cannot be rendered")
            for cam in POLICY_CAMERAS:
                frames[cam].append(env.robot.render(cam, *RENDER_SIZE))
            obs = env.step(action)
    finally:
        env.close()
    return {cam: np.stack(f) for cam, f in frames.items()}


def run_export(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from demodiffusion_core.interop.lerobot import FPS, write_dataset
    from demodiffusion_core.policy.data import episode_files

    start = time.perf_counter()
    total = len(episode_files(args.data))
    bar = tqdm(total=total, desc="export lerobot", unit="ep", file=sys.stderr, leave=False)
    info = write_dataset(_episodes_of(args.data, args.videos), args.out, fps=FPS, robot_type=args.robot_type,
                         videos=args.videos, progress=lambda n: bar.update(n - bar.n))
    bar.close()
    result = {"out": str(args.out), "format": "LeRobotDataset", "codebase_version": info["codebase_version"],
              "fps": info["fps"], "robot_type": info["robot_type"], "episodes": info["total_episodes"],
              "frames": info["total_frames"], "tasks": info["total_tasks"],
              "features": sorted(info["features"]), "seconds": time.perf_counter() - start}
    emit(result, args.json, lambda r: f"wrote {r['episodes']} episodes ({r['frames']} frames, {r['tasks']} tasks) "
         f"to {r['out']} as LeRobotDataset {r['codebase_version']}")
    return 0


def _int(text: str | None, default: int) -> int:
    try:
        return int(text) if text is not None else default
    except ValueError:
        return default


def run_import(args: argparse.Namespace) -> int:
    from demodiffusion_core.atomic import atomic_write
    from demodiffusion_core.interop.lerobot import read_episodes
    from demodiffusion_core.robot.model import PandaModel

    start = time.perf_counter()
    out = args.out
    if out.exists() and any(out.iterdir()):
        raise DemoDiffusionError(f"--out {out}: exists and is not empty; expected a new folder")
    episodes = read_episodes(args.dir, forward_kinematics=PandaModel().fk, videos=False)
    first = next(episodes)  # the refusal (missing features) comes before anything is written
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    entries = []
    for e, ep in enumerate([first, *episodes]):
        task = ep.task or "lerobot"
        name = f"episodes/{task}-{e:06d}.npz"
        arrays = {"q": ep.q, "dq": ep.dq, "gripper_opening": ep.gripper_opening, "tcp_pose": ep.tcp_pose,
                  "object_state": ep.object_state, "actions": ep.actions, "executed_actions": ep.executed_actions,
                  "timestamps": ep.timestamps, "rate_hz": np.float64(15.0), "task": np.str_(task),
                  "prompt": np.str_(ep.prompt), "seed": np.int64(_int(ep.extra.get("seed"), -1)), "layout": np.str_("{}"),
                  "distractors": np.int64(0), "action_noise_std": np.float64(0.0), "format_version": np.int64(1),
                  "source": np.str_(f"lerobot:{args.dir}")}
        atomic_write(out / name, lambda f, a=arrays: np.savez_compressed(f, **a))
        entries.append({"file": name, "task": task, "steps": ep.num_frames, "prompt": ep.prompt})
    manifest = {"format": "demodiffusion-sim-dataset", "format_version": 1, "source": f"lerobot:{args.dir}",
                "created_utc": datetime.now(UTC).isoformat(timespec="seconds"), "rate_hz": 15.0,
                "steps": int(sum(x["steps"] for x in entries)), "episodes": entries}
    atomic_write(out / "manifest.json", lambda f: f.write(json.dumps(manifest, indent=2).encode()))
    result = {"out": str(out), "episodes": len(entries), "frames": int(sum(x["steps"] for x in entries)),
              "prompts": sorted({x["prompt"] for x in entries}), "seconds": time.perf_counter() - start}
    emit(result, args.json, lambda r: f"imported {r['episodes']} episodes ({r['frames']} frames) into {r['out']}")
    return 0
