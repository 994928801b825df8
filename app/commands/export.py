"""`demodiffusion export lerobot` and `demodiffusion import lerobot`: LeRobotDataset v3.0.

Export reads a dataset folder of docs/dataset.md (the simulated pre-training dataset and
the teleop episodes share it: manifest.json + episodes/*.npz) or stored rollouts (the
studio's data or rollouts folder: `lerobot_rollouts`); import writes a dataset folder.
The format mapping is `demodiffusion_core/interop/lerobot.py`.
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
    x = e.add_parser("lerobot", help="a dataset folder (sim dataset, teleop episodes) or stored rollouts as a "
                     "LeRobotDataset v3.0",
                     description="Write the episodes of a dataset folder (docs/dataset.md) or the studio's stored "
                     "rollouts as a LeRobotDataset v3.0: state, velocity, TCP pose, object state, actions, prompts as "
                     "tasks, fps 15. A rollout's object state (and --videos frames) come from replaying it in its "
                     "scene, checked against its log; rollouts that cannot map are refused by name.")
    x.add_argument("--data", required=True, type=Path, help="dataset folder with manifest.json, or stored rollouts: the "
                   "studio's data folder (rollouts/<id>/rollout.mcap), its rollouts folder, or one rollout folder")
    x.add_argument("--out", required=True, type=Path, help="new folder for the LeRobot dataset")
    x.add_argument("--videos", action="store_true", help="also write the policy cameras as videos: the episodes' "
                   "image_<camera> frames, or else rendered by replaying each episode (or rollout) in its recorded scene")
    x.add_argument("--skip-unmappable", action="store_true", help="rollouts: leave out (and list) those that cannot "
                   "map (a real robot's, a deleted demo's, ...) instead of refusing the export")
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


def _dataset_episodes(data: Path, videos: bool):
    """The episodes of a dataset folder (docs/dataset.md); --videos renders the policy
    cameras by replay for episodes without image_<camera> frames."""
    from app.commands.lerobot_replay import replay
    from demodiffusion_core.interop.lerobot import RobotEpisode
    from demodiffusion_core.policy.data import episode_files

    resolve_task = _task_resolver(data) if videos else None
    for path in episode_files(data):
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        images = {k[len("image_"):]: arrays[k] for k in arrays if k.startswith("image_")}
        if videos and not images:
            images = replay(resolve_task(str(arrays["task"])), json.loads(str(arrays["layout"])), arrays["q"],
                            arrays["executed_actions"], f"--videos: {path.name}", render=True).images
        extra = {k: str(arrays[k]) for k in ("task", "seed", "source", "mode", "label", "action_noise_std", "distractors")
                 if k in arrays}
        extra["file"] = path.name
        yield RobotEpisode(q=arrays["q"], dq=arrays["dq"], gripper_opening=arrays["gripper_opening"],
                           tcp_pose=arrays["tcp_pose"], object_state=arrays["object_state"], actions=arrays["actions"],
                           executed_actions=arrays["executed_actions"], timestamps=arrays["timestamps"],
                           prompt=str(arrays["prompt"]), task=str(arrays.get("task", "")),
                           images=images if videos else {}, extra=extra)


def _task_resolver(data: Path):
    """The tasks of a dataset folder by name, as its manifest's generation drew them."""
    from demodiffusion_core.sim.tasks import TASK_CLASSES, make_task

    manifest = json.loads((data / "manifest.json").read_text())
    gen = manifest.get("generation", {})
    family: dict = {}
    if manifest.get("family") == "generalist":
        from demodiffusion_core.sim.skills.family import training_family

        family = {t.name: t for t in training_family(int(gen["variants_per_skill"]), int(gen["family_seed"]))}

    def resolve(name: str):
        if name in family:
            return family[name]
        if name in TASK_CLASSES:
            return make_task(name)
        raise DemoDiffusionError(f"--videos: task {name!r} of this dataset cannot be rebuilt here (not a paper task nor "
                                 "in the manifest's generalist family); its camera frames cannot be rendered")

    return resolve


def _source(data: Path, videos: bool, skip_unmappable: bool) -> tuple[int, object, list[dict]]:
    """(episode count, episode iterator, skipped rollouts) of `--data`: a dataset folder
    (manifest.json) or stored rollouts. Every rollout is mapped (and its replay checked)
    before anything is written, so one that cannot map refuses the export (or, with
    --skip-unmappable, is left out and listed); with --videos each is replayed again
    while writing, to render its frames one rollout at a time."""
    from app.commands.lerobot_rollouts import Unmappable, find_rollouts, rollout_episode
    from demodiffusion_core.policy.data import episode_files

    if (data / "manifest.json").is_file():
        return len(episode_files(data)), _dataset_episodes(data, videos), []
    found = find_rollouts(data)
    if found is None:
        raise DemoDiffusionError(f"--data {data}: neither a dataset folder (manifest.json, docs/dataset.md) nor stored "
                                 "rollouts (DATA/rollouts/<id>/rollout.mcap, ROLLOUTS/<id>/rollout.mcap or "
                                 "<id>/rollout.mcap)")
    from tqdm import tqdm

    folders, demos = found
    episodes, skipped = {}, []
    for folder in tqdm(folders, desc="check rollouts", unit="rollout", file=sys.stderr, leave=False):
        try:
            episodes[folder] = rollout_episode(folder, demos, videos=False)
        except Unmappable as exc:
            skipped.append({"rollout": folder.name, "reason": str(exc)})
    if skipped and not skip_unmappable:
        raise DemoDiffusionError(f"--data {data}: {len(skipped)} of {len(folders)} rollouts cannot be exported as "
                                 "LeRobot episodes (--skip-unmappable leaves them out):\n  "
                                 + "\n  ".join(s["reason"] for s in skipped))
    if not episodes:
        raise DemoDiffusionError(f"--data {data}: none of its {len(folders)} rollouts can be exported")
    if videos:
        return len(episodes), (rollout_episode(f, demos, videos=True) for f in episodes), skipped
    return len(episodes), iter(episodes.values()), skipped


def run_export(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from demodiffusion_core.interop.lerobot import FPS, write_dataset

    start = time.perf_counter()
    if args.out.exists() and any(args.out.iterdir()):  # before minutes of replays
        raise DemoDiffusionError(f"--out {args.out}: exists and is not empty; expected a new folder")
    total, episodes, skipped = _source(args.data, args.videos, args.skip_unmappable)
    bar = tqdm(total=total, desc="export lerobot", unit="ep", file=sys.stderr, leave=False)
    info = write_dataset(episodes, args.out, fps=FPS, robot_type=args.robot_type,
                         videos=args.videos, progress=lambda n: bar.update(n - bar.n))
    bar.close()
    result = {"out": str(args.out), "format": "LeRobotDataset", "codebase_version": info["codebase_version"],
              "fps": info["fps"], "robot_type": info["robot_type"], "episodes": info["total_episodes"],
              "frames": info["total_frames"], "tasks": info["total_tasks"],
              "features": sorted(info["features"]), "skipped": skipped, "seconds": time.perf_counter() - start}
    emit(result, args.json, lambda r: f"wrote {r['episodes']} episodes ({r['frames']} frames, {r['tasks']} tasks) "
         f"to {r['out']} as LeRobotDataset {r['codebase_version']}"
         + "".join(f"\nskipped {s['reason']}" for s in r["skipped"]))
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
