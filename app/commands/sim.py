"""`demodiffusion sim ...`: the simulated tasks, their experts, human demos, data and pictures.

    sim tasks                       each task's name, prompt and success rule
    sim experts --task NAME         the scripted expert's success rate over seeded episodes
    sim human-demo --task NAME      a synthetic human demo: (T, 21, 3) .npy + scene sidecar
    sim replay --task NAME|all      a synthetic human demo retargeted and replayed open loop
    sim dataset --episodes N        the robot pre-training dataset (docs/dataset.md)
    sim render --task NAME          an image strip (and an mp4, if a writer exists) of a rollout

Episodes run in the "eval" random stream, the dataset in the "train" stream, human
demos in the "human" stream (`demodiffusion_core.sim.episodes`).
"""
from __future__ import annotations

import os

# Headless rendering: the GL backend is fixed when mujoco is first imported, and some
# task modules import mujoco before the modules that set this default.
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from app.output import emit  # noqa: E402
from demodiffusion_core.errors import DemoDiffusionError, ValidationError  # noqa: E402


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="simulated tasks: list, run experts, synthesize human demos, make data, render",
                       description="The MuJoCo tabletop tasks: list them, run their scripted experts, synthesize "
                       "human demonstrations, generate the pre-training dataset and render rollouts.")
    simsub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)

    t = simsub.add_parser("tasks", help="list the tasks", description="Each task's name, prompt and success rule: the "
                          "paper tasks (default), or the generalist pre-training family's variants (--family generalist).")
    t.add_argument("--family", choices=("paper", "generalist"), default="paper",
                   help="paper (default: the eight evaluation tasks) or generalist (the pre-training skill family)")
    t.add_argument("--variants-per-skill", type=int, default=8, help="generalist family: variants of each skill (8)")
    t.add_argument("--family-seed", type=int, default=0, help="generalist family: which variants (default 0)")
    _json_flag(t)
    t.set_defaults(func=run_tasks)

    e = simsub.add_parser("experts", help="scripted expert success rate",
                          description="Run the task's scripted expert on seeded episodes (the 'eval' stream: "
                          "seeds S .. S+N-1) and report its success rate.")
    _task_arg(e)
    e.add_argument("--episodes", type=int, default=50, help="number of episodes (default 50)")
    e.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    _scene_args(e, spread=1.0, distractors=2)
    e.add_argument("--action-noise", type=float, default=0.0, help="joint-velocity noise added when executing, rad/s")
    _workers_arg(e)
    _json_flag(e)
    e.set_defaults(func=run_experts)

    h = simsub.add_parser("human-demo", help="synthesize a human demonstration",
                          description="Synthesize a human hand demonstration of the task in its nominal scene and "
                          "write it in the authors' release format: a (T, 21, 3) float64 .npy in the robot base "
                          "frame (NaN = not measured), plus <stem>.scene.json with the scene, the parameters and "
                          "the recommended retargeting tool offset.")
    _task_arg(h)
    h.add_argument("--seed", type=int, default=0, help="seed of the hand, noise and timing draws (default 0)")
    h.add_argument("--out", type=Path, required=True, help="the .npy to write")
    h.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a HumanDemoParams field (repeatable; values read as JSON), "
                   "e.g. --set noise_sigma_m=0.005 --set lateral_offset=[0.01,0]")
    h.add_argument("--clean", action="store_true",
                   help="no capture imperfections and no random jitters (HumanDemoParams.clean()), before --set")
    _strategy_arg(h)
    _json_flag(h)
    h.set_defaults(func=run_human_demo)

    rp = simsub.add_parser("replay", help="replay a synthetic human demo open loop (kinematic retargeting)",
                           description="Synthesize the task's human demo in its nominal scene ('human' stream), "
                           "retarget it with the one Panda tool offset (PANDA_TOOL_OFFSET) and replay it open "
                           "loop: the arm starts at the IK of the first pose and tracks the demo one frame per "
                           "15 Hz step (demodiffusion_core.sim.replay). Prints success and TCP tracking errors.")
    rp.add_argument("--task", required=True, help="task name, or 'all'")
    rp.add_argument("--seed", type=int, default=0, help="demo seed, 'human' stream; also the 'eval' layout seed "
                    "with --placement-noise (default 0)")
    capture = rp.add_mutually_exclusive_group()
    capture.add_argument("--clean", dest="clean", action="store_true", default=True,
                         help="perfect capture, no jitter: HumanDemoParams().clean() (the default)")
    capture.add_argument("--default-noise", dest="clean", action="store_false",
                         help="the default human: tracking noise, glitches, dropouts, time warp, grasp jitter")
    rp.add_argument("--placement-noise", type=float, default=0.0, metavar="M",
                    help="replay in a layout drawn around the nominal one ('eval' stream, no distractors) with "
                    "placement spread M / 0.05, so 0.05 = the evaluation region (+-5 cm); default 0: the nominal scene")
    _strategy_arg(rp)
    _json_flag(rp)
    rp.set_defaults(func=run_replay)

    d = simsub.add_parser("dataset", help="generate the robot pre-training dataset",
                          description="Run the scripted experts in widely drawn scenes ('train' stream, wider "
                          "placements, distractors, noise injection) and keep the successful episodes: one .npz per "
                          "episode plus manifest.json (format: docs/dataset.md). By default the tasks are the "
                          "generalist skill family (no paper task, object or prompt); --tasks or --family paper "
                          "draws the paper tasks instead.")
    d.add_argument("--episodes", type=int, required=True, help="episodes attempted in all, round-robin over tasks")
    d.add_argument("--out", type=Path, required=True, help="output folder")
    d.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    d.add_argument("--tasks", default=None, help="paper tasks: comma-separated task names, or 'all' "
                   "(implies --family paper; default: the family's tasks)")
    d.add_argument("--family", choices=("generalist", "paper"), default=None,
                   help="generalist (default: procedural skill variants without the paper tasks) or paper "
                   "(the eight paper tasks)")
    d.add_argument("--variants-per-skill", type=int, default=8, help="generalist family: variants of each skill (8)")
    d.add_argument("--family-seed", type=int, default=0, help="generalist family: which variants (default 0)")
    d.add_argument("--spread", type=float, default=2.0, help="placement region scale (default 2: twice evaluation's)")
    d.add_argument("--max-distractors", type=int, default=3, help="distractors drawn in 0..this (default 3)")
    d.add_argument("--noise-fraction", type=float, default=0.3, help="fraction of episodes with action noise (0.3)")
    d.add_argument("--noise-std", type=float, default=0.15, help="injected joint-velocity noise, rad/s (0.15)")
    d.add_argument("--start-spread", type=float, default=1.0, help="where the arm starts: 0 the ready posture, "
                   "1 (default) a posture drawn per episode around it (sim/start_pose.py)")
    d.add_argument("--demonstrator", choices=("expert", "person"), default="expert",
                   help="expert (default: the scripted experts) or person: the person-like human's retargeted "
                   "hand executed kinematically (paper tasks and the skill family; sim/person_episodes.py)")
    d.add_argument("--overwrite", action="store_true", help="replace a dataset already in --out")
    _workers_arg(d)
    d.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS", help="run the episodes as Ray tasks: on a "
                   "local Ray of --workers CPUs, or on the cluster at ADDRESS (e.g. auto, ray://head:10001)")
    _json_flag(d)
    d.set_defaults(func=run_dataset)

    r = simsub.add_parser("render", help="save a rollout as an image strip (and an mp4)",
                          description="Run the task's expert on one seeded episode and save frames from a camera: "
                          "an image strip PNG, and an mp4 video when an mp4 writer (OpenCV) is installed.")
    _task_arg(r)
    r.add_argument("--seed", type=int, default=0, help="episode seed, 'eval' stream (default 0)")
    r.add_argument("--out", type=Path, required=True, help="the image strip .png to write")
    r.add_argument("--video", type=Path, help="also write an mp4 video of every step here")
    r.add_argument("--camera", default="exterior", help="camera name (default exterior; also wrist, capture_*)")
    r.add_argument("--frames", type=int, default=8, help="frames in the strip (default 8)")
    r.add_argument("--columns", type=int, default=4, help="frames per row of the strip (default 4)")
    r.add_argument("--width", type=int, default=320, help="frame width, pixels")
    r.add_argument("--height", type=int, default=240, help="frame height, pixels")
    _scene_args(r, spread=1.0, distractors=2)
    _json_flag(r)
    r.set_defaults(func=run_render)


def _json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _task_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task name (see `demodiffusion sim tasks`)")


def _workers_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2; 1 = in this process)")


def _scene_args(p: argparse.ArgumentParser, *, spread: float, distractors: int) -> None:
    p.add_argument("--spread", type=float, default=spread, help=f"placement region scale (default {spread:g})")
    p.add_argument("--distractors", type=int, default=distractors, help=f"distractor objects (default {distractors})")


def _positive(name: str, value: int) -> int:
    if value < 1:
        raise ValidationError(f"--{name}: {value}, expected a positive integer")
    return value


def _non_negative(name: str, value: int) -> int:
    if value < 0:
        raise ValidationError(f"--{name}: {value}, expected a non-negative integer")
    return value


def _task(name: str):
    from demodiffusion_core.sim.tasks import make_task

    return make_task(name)


# ---------------------------------------------------------------------------- tasks


def run_tasks(args: argparse.Namespace) -> int:
    from demodiffusion_core.sim.tasks import TASK_CLASSES

    if args.family == "generalist":
        from demodiffusion_core.sim.skills import training_family

        _positive("variants-per-skill", args.variants_per_skill)
        _non_negative("family-seed", args.family_seed)
        tasks = [t.describe() for t in training_family(args.variants_per_skill, args.family_seed)]
    else:
        tasks = [cls().describe() for cls in TASK_CLASSES.values()]
    emit({"tasks": tasks}, args.json, _human_tasks)
    return 0


def _human_tasks(r: dict) -> str:
    if not r["tasks"]:
        return "no tasks registered"
    return "\n".join(f"{t['name']:24s} {t['prompt']!r}\n{'':24s} success: {t['success_rule']}" for t in r["tasks"])


# --------------------------------------------------------------------------- experts


def run_experts(args: argparse.Namespace) -> int:
    from demodiffusion_core.sim.episodes import EpisodeJob, run_job, run_many

    task = _task(args.task)
    _positive("episodes", args.episodes)
    _non_negative("seed", args.seed)
    _non_negative("distractors", args.distractors)
    _positive("workers", args.workers)
    if not args.spread > 0:
        raise ValidationError(f"--spread: {args.spread}, expected a positive scale")
    if not args.action_noise >= 0:
        raise ValidationError(f"--action-noise: {args.action_noise}, expected a non-negative value in rad/s")
    start = time.perf_counter()
    jobs = [EpisodeJob(task, args.seed + i, args.spread, args.distractors, args.action_noise, "eval")
            for i in range(args.episodes)]
    episodes = run_many(run_job, jobs, args.workers, progress=True, description=task.name)
    seconds = time.perf_counter() - start
    successes = [ep.success for ep in episodes]
    result = {
        "task": task.name,
        "episodes": len(episodes),
        "success_rate": float(np.mean(successes)),
        "seconds": seconds,
        "seed": args.seed,
        "spread": args.spread,
        "distractors": args.distractors,
        "action_noise": args.action_noise,
        "failed_seeds": [ep.seed for ep in episodes if not ep.success],
        "errors": {str(ep.seed): ep.error for ep in episodes if ep.error},
        "mean_steps": float(np.mean([ep.num_steps for ep in episodes])),
    }
    emit(result, args.json, _human_experts)
    return 0


def _human_experts(r: dict) -> str:
    lines = [f"{r['task']}: expert success {100 * r['success_rate']:.1f}% over {r['episodes']} episodes "
             f"(seeds {r['seed']}..{r['seed'] + r['episodes'] - 1}) in {r['seconds']:.1f} s"]
    if r["failed_seeds"]:
        lines.append(f"failed seeds: {r['failed_seeds']}")
    for seed, error in r["errors"].items():
        lines.append(f"seed {seed} raised {error}")
    return "\n".join(lines)


# ------------------------------------------------------------------------ human demo


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    return value


def _override(params, assignments: list[str]):
    """`dataclasses.replace(params, ...)` from FIELD=VALUE strings, values parsed as JSON."""
    fields = {f.name for f in dataclasses.fields(params)}
    changes = {}
    for item in assignments:
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            raise ValidationError(f"--set: {item!r}, expected FIELD=VALUE with FIELD one of {sorted(fields)}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        changes[name] = tuple(value) if isinstance(value, list) else value
    try:
        return dataclasses.replace(params, **changes)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"--set: {exc}") from exc


def _strategy_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--strategy", choices=("person", "robot_plan"), default="person",
                        help="how the synthetic human does the task: person (default: the task's human strategy, "
                        "docs/human-model.md) or robot_plan (the robot expert's plan with a hand attached)")


def scene_sidecar_path(out: Path) -> Path:
    """`demo.npy` -> `demo.scene.json`, beside it."""
    return out.with_name(f"{out.stem}.scene.json")


def run_human_demo(args: argparse.Namespace) -> int:
    from demodiffusion_core.atomic import atomic_write
    from demodiffusion_core.sim.episodes import episode_seed_sequence
    from demodiffusion_core.sim.task import layout_to_dict

    task = _task(args.task)
    _non_negative("seed", args.seed)
    try:
        from demodiffusion_core.sim.human import HumanDemoParams, retarget_tool_offset, synthesize_demo
    except ImportError as exc:
        raise DemoDiffusionError(f"synthetic human demonstrations are not available ({exc})") from exc
    start = time.perf_counter()
    params = HumanDemoParams(strategy=args.strategy)
    params = _override(params.clean() if args.clean else params, args.set)
    rng = np.random.default_rng(episode_seed_sequence(task.name, args.seed, "human"))
    demo = synthesize_demo(task, params, rng)
    hand = demo.hand
    keypoints = np.array(hand.keypoints, dtype=np.float64)  # invalid entries are NaN: the release's "not measured"
    out = args.out if args.out.suffix == ".npy" else args.out.with_name(args.out.name + ".npy")
    atomic_write(out, lambda f: np.save(f, keypoints))
    offset = np.asarray(retarget_tool_offset(params), dtype=np.float64).reshape(3)
    sidecar = {
        "task": task.name,
        "prompt": task.prompt,
        "seed": args.seed,
        "stream": "human",
        "keypoints_file": out.name,
        "frames": int(keypoints.shape[0]),
        "rate_hz": float(hand.rate_hz),
        "invalid_keypoints": int(np.isnan(keypoints).any(axis=-1).sum()),
        "layout": layout_to_dict(demo.layout),
        "params": _jsonable(dataclasses.asdict(demo.params)),
        "retarget_tool_offset": offset.tolist(),
        "true_grasp_point": _jsonable(np.asarray(demo.grasp_point)),
        "note": "keypoints: (T, 21, 3) float64 metres in the robot base frame, NaN = not measured; "
                "retarget with --tool-offset set to retarget_tool_offset; true_grasp_point is this demo's "
                "grasp point in the hand frame (nominal plus the per-demo jitter a user cannot know)",
    }
    scene = scene_sidecar_path(out)
    text = json.dumps(sidecar, indent=1).encode()
    atomic_write(scene, lambda f: f.write(text))
    result = {"task": task.name, "seed": args.seed, "frames": sidecar["frames"], "rate_hz": sidecar["rate_hz"],
              "invalid_keypoints": sidecar["invalid_keypoints"],
              "retarget_tool_offset": sidecar["retarget_tool_offset"],
              "out": str(out), "scene": str(scene), "seconds": time.perf_counter() - start}
    emit(result, args.json, _human_demo)
    return 0


def _human_demo(r: dict) -> str:
    x, y, z = r["retarget_tool_offset"]
    return (f"{r['task']}: {r['frames']} frames at {r['rate_hz']:g} Hz, {r['invalid_keypoints']} invalid keypoints\n"
            f"wrote {r['out']} and {r['scene']}\n"
            f"retarget it with: demodiffusion retarget {r['out']} --tool-offset {x:g} {y:g} {z:g}")


# ---------------------------------------------------------------------------- replay

#: `--placement-noise` metres that make placement spread 1 (the evaluation region).
PLACEMENT_NOISE_PER_SPREAD = 0.05


def run_replay(args: argparse.Namespace) -> int:
    from demodiffusion_core.sim.human import HumanDemoParams
    from demodiffusion_core.sim.replay import replay_report
    from demodiffusion_core.sim.tasks import TASK_CLASSES

    names = list(TASK_CLASSES) if args.task == "all" else [_task(args.task).name]
    _non_negative("seed", args.seed)
    if not (np.isfinite(args.placement_noise) and args.placement_noise >= 0):
        raise ValidationError(f"--placement-noise: {args.placement_noise}, expected metres >= 0")
    params = HumanDemoParams(strategy=args.strategy)
    params = params.clean() if args.clean else params
    spread = args.placement_noise / PLACEMENT_NOISE_PER_SPREAD
    start = time.perf_counter()
    rows = replay_report(names, [args.seed], params, placement_spread=spread)
    results = [{
        "task": r["task"], "success": r["success"], "steps": r["steps"],
        "max_tracking_error_mm": r["max_tracking_error_mm"], "median_tracking_error_mm": r["median_tracking_error_mm"],
        "start_error_mm": r["start_error_mm"], "final_object_state": r["final_object_state"],
        "diagnostics": r["diagnostics"], "unreachable_frames": len(r["retarget"]["unreachable_frames"]),
        "tool_offset_m": r["tool_offset_m"],
    } for r in rows]
    result = {
        "seed": args.seed, "clean": bool(args.clean), "placement_noise_m": float(args.placement_noise),
        "placement_spread": spread, "strategy": args.strategy, "results": results,
        "success_rate": float(np.mean([r["success"] for r in results])),
        "seconds": time.perf_counter() - start,
    }
    emit(result, args.json, _human_replay)
    return 0


def _human_replay(r: dict) -> str:
    scene = "nominal scene" if r["placement_noise_m"] == 0 else f"placement noise {r['placement_noise_m']:g} m"
    lines = [f"open-loop replay, seed {r['seed']}, {'clean capture' if r['clean'] else 'default human noise'}, {scene}"]
    for t in r["results"]:
        lines.append(f"  {t['task']:18s} {'success' if t['success'] else 'FAILED ':7s} {t['steps']:4d} steps  "
                     f"TCP error median {t['median_tracking_error_mm']:5.1f} mm, max {t['max_tracking_error_mm']:5.1f} mm")
    lines.append(f"success {100 * r['success_rate']:.0f}% in {r['seconds']:.1f} s")
    return "\n".join(lines)


# --------------------------------------------------------------------------- dataset


def run_dataset(args: argparse.Namespace) -> int:
    from demodiffusion_core.sim.dataset import DatasetConfig, generate_dataset
    _positive("episodes", args.episodes)
    _non_negative("seed", args.seed)
    _non_negative("max-distractors", args.max_distractors)
    _positive("workers", args.workers)
    _positive("variants-per-skill", args.variants_per_skill)
    _non_negative("family-seed", args.family_seed)
    if args.tasks is not None and args.family == "generalist":
        raise ValidationError("--tasks: names paper tasks, expected it without --family generalist "
                              "(or with --family paper)")
    family = args.family or ("paper" if args.tasks is not None else "generalist")
    names: tuple[str, ...] = ()
    if args.tasks not in (None, "all"):
        names = tuple(n.strip() for n in args.tasks.split(",") if n.strip())
        for n in names:
            _task(n)  # an unknown name fails here, with the list of known ones
    config = DatasetConfig(episodes=args.episodes, seed=args.seed, tasks=names, spread=args.spread,
                           max_distractors=args.max_distractors, noise_fraction=args.noise_fraction,
                           noise_std=args.noise_std, workers=args.workers, family=family,
                           start_spread=args.start_spread, demonstrator=args.demonstrator,
                           variants_per_skill=args.variants_per_skill, family_seed=args.family_seed,
                           ray_address=args.ray)
    summary = generate_dataset(args.out, config, overwrite=args.overwrite, progress=True)
    emit(summary.as_dict() | {"manifest": str(args.out / "manifest.json")}, args.json, _human_dataset)
    return 0


def _human_dataset(r: dict) -> str:
    lines = [f"kept {r['kept']} of {r['attempted']} episodes ({r['steps']} steps) in {r['seconds']:.1f} s "
             f"({r['episodes_per_second']:.2f} episodes/s); {r['errors']} raised"]
    for name, c in r["per_task"].items():
        lines.append(f"  {name:24s} kept {c['kept']}/{c['attempted']}")
    if set(r["per_skill"]) != set(r["per_task"]):
        for name, c in r["per_skill"].items():
            lines.append(f"  skill {name:18s} kept {c['kept']}/{c['attempted']}")
    lines.append(f"wrote {r['manifest']}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- render


def mp4_writer_available() -> bool:
    """Whether OpenCV (the optional `capture` extra) can write mp4 here."""
    try:
        import cv2  # noqa: F401
    except ImportError:
        return False
    return True


def _write_mp4(path: Path, frames: list[np.ndarray], fps: float) -> None:
    import tempfile

    import cv2

    height, width = frames[0].shape[:2]
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
        tmp_path = Path(tmp) / "video.mp4"
        writer = cv2.VideoWriter(str(tmp_path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not writer.isOpened():
            raise DemoDiffusionError(f"--video: OpenCV could not open an mp4 writer for {path}")
        for frame in frames:
            writer.write(np.ascontiguousarray(frame[:, :, ::-1]))
        writer.release()
        tmp_path.replace(path)


def image_strip(frames: list[np.ndarray], labels: list[str], columns: int) -> np.ndarray:
    """Frames (H, W, 3) uint8 in a grid, `columns` per row, each with its label on top."""
    from PIL import Image, ImageDraw

    height, width = frames[0].shape[:2]
    rows = -(-len(frames) // columns)
    grid = Image.new("RGB", (columns * width, rows * height), "white")
    for i, (frame, label) in enumerate(zip(frames, labels)):
        tile = Image.fromarray(frame)
        draw = ImageDraw.Draw(tile)
        draw.rectangle([0, 0, width, 14], fill=(0, 0, 0))
        draw.text((4, 1), label, fill=(255, 255, 255))
        grid.paste(tile, ((i % columns) * width, (i // columns) * height))
    return np.asarray(grid)


def run_render(args: argparse.Namespace) -> int:
    from PIL import Image

    from demodiffusion_core.atomic import atomic_write
    from demodiffusion_core.sim.episodes import run_expert_episode

    task = _task(args.task)
    _non_negative("seed", args.seed)
    _non_negative("distractors", args.distractors)
    _positive("frames", args.frames)
    _positive("columns", args.columns)
    _positive("width", args.width)
    _positive("height", args.height)
    if args.video is not None and not mp4_writer_available():
        raise DemoDiffusionError("--video: no mp4 writer here (OpenCV is not installed: the `capture` extra); "
                                 "the image strip (--out) still works")
    start = time.perf_counter()
    frames: list[np.ndarray] = []
    times: list[float] = []

    def grab(env) -> None:
        if args.camera not in env.robot.camera_names:
            raise ValidationError(f"--camera: {args.camera!r}, expected one of {list(env.robot.camera_names)}")
        frames.append(env.robot.render(args.camera, args.width, args.height))
        times.append(env.data.time)

    episode = run_expert_episode(task, args.seed, spread=args.spread, distractors=args.distractors, on_step=grab)
    picks = np.unique(np.linspace(0, len(frames) - 1, min(args.frames, len(frames))).round().astype(int))
    labels = [f"step {i} | t = {times[i]:.2f} s" for i in picks]
    labels[-1] += " | success" if episode.success else " | FAILED"
    strip = image_strip([frames[i] for i in picks], labels, min(args.columns, len(picks)))
    out = args.out if args.out.suffix.lower() == ".png" else args.out.with_name(args.out.name + ".png")
    atomic_write(out, lambda f: Image.fromarray(strip).save(f, format="PNG"))
    result = {"task": task.name, "seed": args.seed, "success": episode.success, "steps": episode.num_steps,
              "camera": args.camera, "frames": len(picks), "out": str(out)}
    if args.video is not None:
        _write_mp4(args.video, frames, episode.rate_hz)
        result["video"] = str(args.video)
    result["seconds"] = time.perf_counter() - start
    emit(result, args.json, lambda r: "\n".join(
        [f"{r['task']} seed {r['seed']}: {'success' if r['success'] else 'failure'} in {r['steps']} steps",
         f"wrote {r['out']}"] + ([f"wrote {r['video']}"] if "video" in r else [])))
    return 0
