"""The robot pre-training dataset: scripted experts in many scenes, for the generalist policy.

The policy that DemoDiffusion refines with must be a generalist (Pi-0 on DROID in the
paper), so its data are drawn more widely than the evaluation setups:

- the tasks of a family (`family`), the episodes dealt round-robin: by default the
  "generalist" family (`demodiffusion_core.sim.skills.training_family`: procedural
  variants of closing lids and doors, dragging, wiping and placing, without the
  paper's eight tasks, their objects or prompts, so the prior meets those as unseen
  tasks); "paper" = the eight registered paper tasks (or a chosen subset, `tasks`),
  for the task-trained ablation and for held-out expert episodes of those tasks;
- placements from the task's region scaled by `spread` (2 by default: twice the
  evaluation region);
- 0 to `max_distractors` distractor objects, uniformly;
- a fraction `noise_fraction` of the episodes with Gaussian joint-velocity noise of
  `noise_std` rad/s injected into every executed action, for recovery data. The label
  stays the clean expert action, which the expert computes from the state the noise
  led to (DART-style), so the policy learns how to come back;
- the "train" random stream (`demodiffusion_core.sim.episodes`), independent of the
  "eval" stream the evaluation scenes come from: the exact evaluation scenes are held
  out.

Only successful episodes are kept; the manifest counts the attempts, the kept ones and
the failures per task, with each failure's seed (and error message, if it raised).

Format (format_version 1)
-------------------------
A folder::

    DIR/manifest.json
    DIR/episodes/<task>-<seed:06d>.npz      one per kept episode

Each episode is a compressed `.npz` (`numpy.load(path)` reads it; no pickles). N is the
number of control steps (15 Hz); observation arrays are taken before each action:

    q                (N, 7)    float64  arm joint positions, rad
    dq               (N, 7)    float64  arm joint velocities, rad/s
    gripper_opening  (N,)      float64  finger separation / 8 cm, 1 = open
    tcp_pose         (N, 4, 4) float64  TCP (panda_hand_tcp) pose, robot base frame, m
    object_state     (N, 11)   float64  target position (3), target quat_wxyz (4),
                                        goal position (3), articulation angle (1, rad)
    actions          (N, 8)    float64  the label: clean expert DROID action,
                                        7 joint velocities (rad/s) + gripper closing [0, 1]
    executed_actions (N, 8)    float64  what the robot was sent (actions + injected noise)
    timestamps       (N,)      float64  simulation time, s
    rate_hz          ()        float64  control rate
    task             ()        str      task name
    prompt           ()        str      the task's instruction
    seed             ()        int64    episode seed in the "train" stream
    layout           ()        str      JSON of `sim.task.layout_to_dict(layout)`
    distractors      ()        int64    number of distractor objects
    action_noise_std ()        float64  injected noise, rad/s (0 = clean episode)
    format_version   ()        int64    1

`manifest.json` holds: `format` ("demodiffusion-sim-dataset"), `format_version`,
`created_utc`, `code_version` ("<package version>+<git commit>", "-dirty" when the
tree had changes; `demodiffusion_core.version`), `generation` (every parameter of `DatasetConfig`), `family` ("generalist", "paper" or
"custom" for tasks handed in), `training_tasks` (name, prompt and skill of every task
the episodes were drawn from), `counts` (attempted, kept, failed, errors, and the
same per task and per skill), `steps` (control steps kept),
`rate_hz`, `episodes` (one entry per file: file, task, seed, steps, distractors,
action_noise_std) and `failures` (task, seed, error). Every file is written atomically
and the manifest last, so a folder without a manifest is an unfinished generation.

No LeRobotDataset export exists yet: the layout above maps onto it directly (one
episode per file, `observation.state` from q/gripper/tcp/object arrays, `action`),
but writing its parquet and metadata files was left for later.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable

import numpy as np

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.policy.config import DEMONSTRATORS
from demodiffusion_core.sim.episodes import STREAMS, EpisodeJob, ExpertEpisode, imap_many, lost_job, run_job
from demodiffusion_core.sim.task import OBJECT_STATE_DIM, Task
from demodiffusion_core.version import code_version

FORMAT = "demodiffusion-sim-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
EPISODES_DIR = "episodes"
#: Task families a dataset can be drawn from (see `DatasetConfig.family`).
FAMILIES = ("generalist", "paper")
#: Spawn key of the generator that draws each episode's distractor count and noise.
_PLAN_KEY = 0x5EED


@dataclass(frozen=True)
class DatasetConfig:
    """How the pre-training dataset is drawn.

    Attributes:
        episodes: episodes attempted in all, dealt round-robin over the tasks (the
            k-th episode of a task has seed `seed + k` in the "train" stream).
        seed: base seed.
        tasks: task names; empty = every registered task.
        spread: placement region scale (1 = the evaluation region).
        max_distractors: distractor count drawn uniformly in 0..max_distractors.
        noise_fraction: fraction of episodes with action noise, in [0, 1].
        noise_std: injected joint-velocity noise, rad/s, on those episodes. 0.15 by
            default: measured on pick_bear at spread 2, the expert still succeeded in
            8/8 episodes at 0.1 rad/s, 7/8 at 0.2 and 2/8 at 0.3 (failed episodes are
            dropped, so more noise costs episodes, not label quality).
        workers: worker processes (1 = in this process).
        family: which tasks when `tasks` is empty: "generalist" (the skill family) or
            "paper" (every registered paper task). Naming `tasks` needs "paper".
        variants_per_skill: variants of each skill in the generalist family.
        family_seed: the generalist family's seed (which variants), independent of
            `seed` (which scenes).
        ray_address: run the episodes as Ray tasks: "local" (a local Ray of `workers`
            CPUs) or a cluster's address; None: the process pool. Same seeds, same data.
        start_spread: where each episode's arm starts: 0 the ready posture (the
            recipe of the priors before this field); 1 (default) a posture drawn from
            the episode's seed in `sim.start_pose.StartRegion`, so the prior has seen
            the arm start where a person's demo puts it.
        demonstrator: "expert" (default, the scripted experts) or "person": the
            person-like human does each task in the episode's scene (a paper task's
            strategy, or a family variant's skill's: `sim.skills.person`) and its
            retargeted hand is executed kinematically (`sim.person_episodes`); no
            action noise and no start posture apply to it.
    """

    episodes: int
    seed: int = 0
    tasks: tuple[str, ...] = ()
    spread: float = 2.0
    max_distractors: int = 3
    noise_fraction: float = 0.3
    noise_std: float = 0.15
    workers: int = 2
    family: str = "generalist"
    variants_per_skill: int = 8
    family_seed: int = 0
    ray_address: str | None = None
    start_spread: float = 1.0
    demonstrator: str = "expert"

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValidationError(f"family: {self.family!r}, expected one of {', '.join(FAMILIES)}")
        if self.tasks and self.family != "paper":
            raise ValidationError(f"tasks: {list(self.tasks)} are paper tasks, expected family 'paper' with them "
                                  f"(not {self.family!r})")
        for name in ("episodes", "workers", "variants_per_skill"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValidationError(f"{name}: {value!r}, expected a positive integer")
        for name in ("seed", "max_distractors", "family_seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValidationError(f"{name}: {value!r}, expected a non-negative integer")
        if not self.spread > 0:
            raise ValidationError(f"spread: {self.spread}, expected a positive scale")
        if not 0.0 <= self.noise_fraction <= 1.0:
            raise ValidationError(f"noise_fraction: {self.noise_fraction}, expected a value in [0, 1]")
        if not self.noise_std >= 0.0:
            raise ValidationError(f"noise_std: {self.noise_std}, expected a non-negative value in rad/s")
        if self.demonstrator not in DEMONSTRATORS:
            raise ValidationError(f"demonstrator: {self.demonstrator!r}, expected one of {', '.join(DEMONSTRATORS)}")
        if not self.start_spread >= 0.0:
            raise ValidationError(f"start_spread: {self.start_spread}, expected a scale >= 0 (0: the ready posture)")
        object.__setattr__(self, "tasks", tuple(self.tasks))


@dataclass(frozen=True)
class DatasetSummary:
    """What a generation produced (also in the manifest)."""

    out: Path
    attempted: int
    kept: int
    failed: int
    errors: int
    steps: int
    per_task: dict[str, dict[str, int]]
    seconds: float
    per_skill: dict[str, dict[str, int]] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self) | {"out": str(self.out),
                               "episodes_per_second": self.attempted / self.seconds if self.seconds > 0 else None}


def family_tasks(config: DatasetConfig) -> list[Task]:
    """The tasks `config` draws from: its named paper tasks, every paper task
    (family "paper"), or the generalist skill family."""
    from demodiffusion_core.sim.tasks import TASK_CLASSES, make_task

    if config.family == "paper":
        return [make_task(name) for name in (config.tasks or tuple(TASK_CLASSES))]
    from demodiffusion_core.sim.skills import training_family

    return training_family(config.variants_per_skill, config.family_seed)


def plan_jobs(config: DatasetConfig, tasks: list[Task]) -> list[EpisodeJob]:
    """The episodes to attempt: task, seed, distractors and noise of each, from the seed."""
    if not tasks:
        raise ValidationError("tasks: none registered or chosen, expected at least one task")
    rng = np.random.default_rng(np.random.SeedSequence(int(config.seed), spawn_key=(STREAMS["train"], _PLAN_KEY)))
    distractors = rng.integers(0, config.max_distractors + 1, size=config.episodes)
    noisy = rng.random(config.episodes) < config.noise_fraction
    return [
        EpisodeJob(task=tasks[j % len(tasks)], seed=int(config.seed) + j // len(tasks), spread=config.spread,
                   distractors=int(distractors[j]), action_noise_std=config.noise_std if noisy[j] else 0.0,
                   stream="train", start_spread=config.start_spread, demonstrator=config.demonstrator)
        for j in range(config.episodes)
    ]


def episode_filename(task_name: str, seed: int) -> str:
    return f"{task_name}-{seed:06d}.npz"


def episode_arrays(ep: ExpertEpisode) -> dict[str, np.ndarray]:
    """The `.npz` contents of one episode (see the module docstring)."""
    return {
        "q": ep.q, "dq": ep.dq, "gripper_opening": ep.gripper_opening, "tcp_pose": ep.tcp_pose,
        "object_state": ep.object_state, "actions": ep.actions, "executed_actions": ep.executed_actions,
        "timestamps": ep.timestamps, "rate_hz": np.float64(ep.rate_hz), "task": np.str_(ep.task_name),
        "prompt": np.str_(ep.prompt), "seed": np.int64(ep.seed), "layout": np.str_(json.dumps(ep.layout_dict())),
        "distractors": np.int64(ep.distractors), "action_noise_std": np.float64(ep.action_noise_std),
        "format_version": np.int64(FORMAT_VERSION),
    }


def _prepare_folder(out: Path, overwrite: bool) -> None:
    episodes = out / EPISODES_DIR
    old = [out / MANIFEST] if (out / MANIFEST).exists() else []
    old += sorted(episodes.glob("*.npz")) if episodes.is_dir() else []
    if old and not overwrite:
        raise ValidationError(f"out: {out} already holds a dataset ({len(old)} files), expected a new or empty "
                              "folder (or overwrite it: --overwrite)")
    for path in old:  # only what a generation writes
        path.unlink()
    episodes.mkdir(parents=True, exist_ok=True)


def _write_json(path: Path, data: dict) -> None:
    text = json.dumps(data, indent=1).encode()
    atomic_write(path, lambda f: f.write(text))


def generate_dataset(
    out: str | Path,
    config: DatasetConfig,
    *,
    tasks: Iterable[Task] | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> DatasetSummary:
    """Run the experts and write the dataset folder (see the module docstring).

    Args:
        out: the folder (created if needed; refused if it already holds a dataset,
            unless `overwrite`).
        config: what to draw.
        tasks: the task objects (default: `config.tasks` from the registry, or every
            registered task).
        overwrite: delete an earlier generation's manifest and episodes first.
        progress: tqdm bar on stderr.
    """
    from demodiffusion_core.sim.skills import skill_of

    start = time.perf_counter()
    out = Path(out)
    family = config.family if tasks is None else "custom"
    tasks = family_tasks(config) if tasks is None else list(tasks)
    jobs = plan_jobs(config, tasks)
    _prepare_folder(out, overwrite)
    per_task = {t.name: {"attempted": 0, "kept": 0, "failed": 0, "errors": 0} for t in tasks}
    skills = {t.name: skill_of(t) for t in tasks}
    entries, failures, steps, rate = [], [], 0, None
    for ep in imap_many(run_job, jobs, config.workers, progress, description="dataset", ray_address=config.ray_address,
                        lost=lost_job):
        counts = per_task[ep.task_name]
        counts["attempted"] += 1
        if not ep.success:
            counts["failed"] += 1
            counts["errors"] += ep.error is not None
            failures.append({"task": ep.task_name, "seed": ep.seed, "error": ep.error})
            continue
        name = episode_filename(ep.task_name, ep.seed)
        arrays = episode_arrays(ep)
        atomic_write(out / EPISODES_DIR / name, lambda f, a=arrays: np.savez_compressed(f, **a))
        counts["kept"] += 1
        steps += ep.num_steps
        rate = ep.rate_hz
        entries.append({"file": f"{EPISODES_DIR}/{name}", "task": ep.task_name, "seed": ep.seed,
                        "steps": ep.num_steps, "distractors": ep.distractors,
                        "action_noise_std": ep.action_noise_std})
    seconds = time.perf_counter() - start
    per_skill: dict[str, dict[str, int]] = {}
    for name, counts in per_task.items():
        total = per_skill.setdefault(skills[name], dict.fromkeys(counts, 0))
        for key, value in counts.items():
            total[key] += value
    summary = DatasetSummary(
        out=out, attempted=len(jobs), kept=len(entries), failed=len(failures),
        errors=sum(c["errors"] for c in per_task.values()), steps=steps, per_task=per_task, seconds=seconds,
        per_skill=per_skill,
    )
    _write_json(out / MANIFEST, {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "code_version": code_version(),
        "generation": asdict(config) | {"tasks": [t.name for t in tasks], "stream": "train"},
        "family": family,
        "training_tasks": [{"name": t.name, "prompt": t.prompt, "skill": skills[t.name]} for t in tasks],
        "counts": {"attempted": summary.attempted, "kept": summary.kept, "failed": summary.failed,
                   "errors": summary.errors, "per_task": per_task, "per_skill": per_skill},
        "steps": steps,
        "rate_hz": rate,
        "object_state_dim": OBJECT_STATE_DIM,
        "action": "7 joint velocities (rad/s) + gripper closing in [0, 1] (1 = closed), DROID convention",
        "episodes": entries,
        "failures": failures,
        "seconds": seconds,
    })
    return summary


def load_manifest(folder: str | Path) -> dict:
    """Read and check a dataset folder's manifest."""
    path = Path(folder) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise DemoFormatError(f"{path}: no manifest; expected a folder written by `demodiffusion sim dataset` "
                              "(a folder without one is an unfinished generation)") from None
    except json.JSONDecodeError as exc:
        raise DemoFormatError(f"{path}: not JSON ({exc})") from exc
    if manifest.get("format") != FORMAT or manifest.get("format_version") != FORMAT_VERSION:
        raise DemoFormatError(f"{path}: format {manifest.get('format')!r} version {manifest.get('format_version')!r}, "
                              f"expected {FORMAT!r} version {FORMAT_VERSION}")
    return manifest


def load_episode(path: str | Path) -> dict[str, np.ndarray]:
    """One episode's arrays (strings and scalars as 0-d arrays; `layout` is JSON text)."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    version = int(arrays.get("format_version", -1))
    if version != FORMAT_VERSION:
        raise DemoFormatError(f"{path}: episode format_version {version}, expected {FORMAT_VERSION}")
    return arrays
