"""Seeded expert episodes, and running many of them on several cores.

Seeds and streams
-----------------
Every episode is reproducible from `(task name, stream, seed)`. Its randomness comes
from `episode_seed_sequence`:

    numpy.random.SeedSequence(entropy=seed, spawn_key=(STREAMS[stream], crc32(task name)))

and its two children: the first draws the layout (`Task.sample_layout`), the second the
injected action noise, so adding noise never changes the scene. The stream separates
uses of the same integer seed:

- "eval": evaluation and the expert success table (`demodiffusion sim experts`);
- "train": the pre-training dataset (`demodiffusion_core.sim.dataset`);
- "human": the synthetic human demonstrations.

Different spawn keys give statistically independent generators, so a pre-training
layout drawn with seed 7 is not the evaluation layout with seed 7 (nor any other
evaluation layout: the placements are continuous draws, and an exact repeat has
probability zero). The training data also use a wider placement region (spread 2) and
a different distractor count, so the exact evaluation scenes are held out.
`tests/sim/test_dataset.py` checks that the streams give different layouts.

Parallelism
-----------
`run_many` runs a picklable function over jobs in worker processes made with the
"spawn" start method. Checked here: with "fork", physics in the children was fine
and bit-identical, but a child that rendered after the parent had made an EGL
context hung (the GL state does not survive a fork); "forkserver" and "spawn" both
worked. Spawn is used, as it is also the only method on every platform. The cost is
a second or two of imports per worker (more on a loaded machine), once per call. Jobs must carry everything a worker needs:
pass `Task` instances (their class must be importable by module path), not names
registered at run time in the parent only.
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; before mujoco is first imported

import functools  # noqa: E402
import multiprocessing  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import zlib  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Callable, Iterable, Iterator, Sequence, TypeVar  # noqa: E402

import numpy as np  # noqa: E402

from demodiffusion_core.errors import ValidationError  # noqa: E402
from demodiffusion_core.sim.task import OBJECT_STATE_DIM, Layout, Observation, Task, TaskEnv, layout_to_dict  # noqa: E402

#: Spawn-key codes of the random streams (see the module docstring).
STREAMS: dict[str, int] = {"eval": 0, "train": 1, "human": 2}

J = TypeVar("J")
R = TypeVar("R")


def episode_seed_sequence(task_name: str, seed: int, stream: str = "eval") -> np.random.SeedSequence:
    """The seed sequence of one episode (see the module docstring).

    Args:
        task_name: the task's `name` (hashed with CRC-32, stable across processes).
        seed: a non-negative integer.
        stream: one of `STREAMS`.
    """
    if stream not in STREAMS:
        raise ValidationError(f"stream: {stream!r}, expected one of {list(STREAMS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValidationError(f"seed: {seed!r}, expected a non-negative integer")
    return np.random.SeedSequence(int(seed), spawn_key=(STREAMS[stream], zlib.crc32(task_name.encode())))


def episode_layout(task: Task, seed: int, *, stream: str = "eval", spread: float = 1.0, distractors: int = 2) -> Layout:
    """The layout of episode `seed` in `stream` (what `run_expert_episode` runs in)."""
    layout_seq, _ = episode_seed_sequence(task.name, seed, stream).spawn(2)
    return task.sample_layout(np.random.default_rng(layout_seq), spread=spread, distractors=distractors)


def observation_arrays(observations: Sequence[Observation]) -> dict[str, np.ndarray]:
    """The per-step arrays of `ExpertEpisode` from N observations: q, dq (N, 7),
    gripper_opening (N,), tcp_pose (N, 4, 4), object_state (N, OBJECT_STATE_DIM),
    timestamps (N,) seconds."""
    obs = list(observations)
    return {
        "q": np.array([o.robot.q for o in obs]).reshape(-1, 7),
        "dq": np.array([o.robot.dq for o in obs]).reshape(-1, 7),
        "gripper_opening": np.array([o.robot.gripper_opening for o in obs], dtype=np.float64),
        "tcp_pose": np.array([o.robot.tcp_pose for o in obs]).reshape(-1, 4, 4),
        "object_state": np.array([o.object_state for o in obs]).reshape(-1, OBJECT_STATE_DIM),
        "timestamps": np.array([o.robot.time for o in obs], dtype=np.float64),
    }


@dataclass(frozen=True, eq=False)
class ExpertEpisode:
    """One scripted-expert episode, as arrays (cheap to send between processes).

    N is the number of control steps; the observations are taken before each action.

    Attributes:
        task_name, prompt: the task.
        seed, stream: what the episode's randomness came from.
        spread, distractors, action_noise_std: the episode's settings.
        layout: the scene.
        success: the task's success check at the end.
        q, dq: (N, 7) arm joints, rad and rad/s.
        gripper_opening: (N,) in [0, 1], 1 = open.
        tcp_pose: (N, 4, 4) TCP pose, robot base frame.
        object_state: (N, OBJECT_STATE_DIM) see `sim.task.OBJECT_STATE_DIM`.
        timestamps: (N,) simulation time, seconds.
        actions: (N, 8) the clean expert actions (the labels).
        executed_actions: (N, 8) what was sent to the robot: the clean action plus
            the injected joint-velocity noise (equal to `actions` without noise).
        rate_hz: control rate.
        seconds: wall-clock time of the episode, including building the scene.
        error: why the episode could not run (then success is False and the arrays
            are empty), else None.
    """

    task_name: str
    prompt: str
    seed: int
    stream: str
    spread: float
    distractors: int
    action_noise_std: float
    layout: Layout | None
    success: bool
    q: np.ndarray
    dq: np.ndarray
    gripper_opening: np.ndarray
    tcp_pose: np.ndarray
    object_state: np.ndarray
    timestamps: np.ndarray
    actions: np.ndarray
    executed_actions: np.ndarray
    rate_hz: float
    seconds: float
    error: str | None = None

    @property
    def num_steps(self) -> int:
        return len(self.actions)

    def layout_dict(self) -> dict | None:
        return None if self.layout is None else layout_to_dict(self.layout)


def _empty_arrays() -> dict[str, np.ndarray]:
    return {
        "q": np.zeros((0, 7)), "dq": np.zeros((0, 7)), "gripper_opening": np.zeros(0),
        "tcp_pose": np.zeros((0, 4, 4)), "object_state": np.zeros((0, OBJECT_STATE_DIM)),
        "timestamps": np.zeros(0), "actions": np.zeros((0, 8)), "executed_actions": np.zeros((0, 8)),
    }


@dataclass
class _ObservedTaskEnv(TaskEnv):
    """A `TaskEnv` that calls `on_step(env)` after every step (for rendering a rollout)."""

    on_step: Callable[[TaskEnv], None] | None = field(default=None, repr=False)

    def step(self, action: np.ndarray):  # noqa: ANN201 - same as TaskEnv.step
        obs = super().step(action)
        if self.on_step is not None:
            self.on_step(self)
        return obs


@functools.lru_cache(maxsize=1)
def _process_solver():
    """One IK solver per process, made on first use (it is stateless between calls)."""
    from demodiffusion_core.robot.ik import IKSolver

    return IKSolver()


def _resolve(task: Task | str) -> Task:
    if isinstance(task, str):
        from demodiffusion_core.sim.tasks import make_task

        return make_task(task)
    return task


def run_expert_episode(
    task: Task | str,
    seed: int,
    *,
    spread: float = 1.0,
    distractors: int = 2,
    action_noise_std: float = 0.0,
    stream: str = "eval",
    solver=None,
    on_step: Callable[[TaskEnv], None] | None = None,
    start_spread: float = 0.0,
) -> ExpertEpisode:
    """Run the task's scripted expert once, in the layout of `(task, stream, seed)`.

    Args:
        task: the task, or a registered task's name.
        seed: non-negative episode seed.
        spread: placement region scale (1 = the evaluation region).
        distractors: number of distractor objects.
        action_noise_std: standard deviation (rad/s) of Gaussian noise added to every
            executed joint velocity (recovery data). The recorded label is the clean
            expert action, computed from the state the noise led to.
        stream: random stream, one of `STREAMS` ("eval" by default).
        solver: IK solver to reuse (default: one per process).
        on_step: called as `on_step(env)` after the reset and after every step.
        start_spread: where the arm starts: 0 the ready posture; > 0 a posture drawn
            from the episode's seed in `sim.start_pose.StartRegion` scaled by this.

    Returns:
        The episode's arrays and success.
    """
    if not action_noise_std >= 0.0:
        raise ValidationError(f"action_noise_std: {action_noise_std}, expected a non-negative value in rad/s")
    if isinstance(distractors, bool) or int(distractors) != distractors or distractors < 0:
        raise ValidationError(f"distractors: {distractors!r}, expected a non-negative integer")
    if not spread > 0.0:
        raise ValidationError(f"spread: {spread}, expected a positive scale")
    if not start_spread >= 0.0:
        raise ValidationError(f"start_spread: {start_spread}, expected a scale >= 0 (0: the ready posture)")
    from demodiffusion_core.sim.expert import run_plan
    from demodiffusion_core.sim.start_pose import sample_start_q

    task = _resolve(task)
    start = time.perf_counter()
    # The third child draws the start: the first two are unchanged by it (same layout, same noise).
    layout_seq, noise_seq, start_seq = episode_seed_sequence(task.name, seed, stream).spawn(3)
    layout = task.sample_layout(np.random.default_rng(layout_seq), spread=spread, distractors=int(distractors))
    noise_rng = np.random.default_rng(noise_seq)
    noises: list[np.ndarray] = []

    def noise(_step: int) -> np.ndarray:
        n = noise_rng.normal(0.0, action_noise_std, 7)
        noises.append(n)
        return n

    solver = solver or _process_solver()
    start_q = sample_start_q(solver, np.random.default_rng(start_seq), start_spread) if start_spread > 0 else None
    env = _ObservedTaskEnv(task, layout, on_step=on_step)
    try:
        env.reset(start_q)
        if on_step is not None:
            on_step(env)
        record = run_plan(env, task.expert_plan(env), solver,
                          action_noise=noise if action_noise_std > 0 else None)
        rate = env.robot.config.control_hz
    finally:
        env.close()
    obs = record.observations
    actions = np.asarray(record.actions, dtype=np.float64).reshape(-1, 8)
    executed = actions.copy()
    if noises:
        executed[:, :7] += np.asarray(noises)
    return ExpertEpisode(
        task_name=task.name, prompt=task.prompt, seed=int(seed), stream=stream, spread=float(spread),
        distractors=int(distractors), action_noise_std=float(action_noise_std), layout=layout,
        success=bool(record.success), **observation_arrays(obs),
        actions=actions, executed_actions=executed, rate_hz=float(rate),
        seconds=time.perf_counter() - start,
    )


@dataclass(frozen=True)
class EpisodeJob:
    """One expert episode to run in a worker: the arguments of `run_expert_episode`.

    `task` should be a Task object: a name resolves in the worker's own registry, which
    lacks tasks registered at run time in the parent.
    """

    task: Task | str
    seed: int
    spread: float = 1.0
    distractors: int = 2
    action_noise_std: float = 0.0
    stream: str = "eval"
    start_spread: float = 0.0
    demonstrator: str = "expert"


def run_job(job: EpisodeJob) -> ExpertEpisode:
    """Run one job; an exception becomes a failed episode carrying its message.

    A simulation that blows up, or an expert whose IK fails, is a failed episode of
    that seed, not the end of a long batch. The message says which seed and why.
    """
    start = time.perf_counter()
    task = _resolve(job.task)
    try:
        if job.demonstrator == "person":
            from demodiffusion_core.sim.person_episodes import run_person_episode

            return run_person_episode(task, job.seed, spread=job.spread, distractors=job.distractors,
                                      stream=job.stream, solver=_process_solver())
        return run_expert_episode(task, job.seed, spread=job.spread, distractors=job.distractors,
                                  action_noise_std=job.action_noise_std, stream=job.stream,
                                  start_spread=job.start_spread)
    except Exception as exc:  # noqa: BLE001 - reported per episode, see the docstring
        return _failed_episode(job, task, f"{type(exc).__name__}: {exc}", time.perf_counter() - start)


def _failed_episode(job: EpisodeJob, task: Task, error: str, seconds: float) -> ExpertEpisode:
    return ExpertEpisode(
        task_name=task.name, prompt=task.prompt, seed=int(job.seed), stream=job.stream,
        spread=float(job.spread), distractors=int(job.distractors), action_noise_std=float(job.action_noise_std),
        layout=None, success=False, **_empty_arrays(), rate_hz=0.0, seconds=seconds, error=error,
    )


def lost_job(job: EpisodeJob, error: BaseException) -> ExpertEpisode:
    """The failed episode of a job whose worker died twice (Ray; see `imap_many`)."""
    return _failed_episode(job, _resolve(job.task), f"worker lost twice: {type(error).__name__}: {error}", 0.0)


def imap_many(
    fn: Callable[[J], R],
    jobs: Sequence[J] | Iterable[J],
    workers: int = 2,
    progress: bool = True,
    *,
    description: str = "episodes",
    ray_address: str | None = None,
    lost: Callable[[J, BaseException], R] | None = None,
) -> Iterator[R]:
    """Yield `fn(job)` for each job, in job order, computed on `workers` spawned processes.

    Results come back as they finish (in order), so a caller can write each one and
    drop it instead of holding them all. Arguments as in `run_many`.
    """
    from tqdm import tqdm

    jobs = list(jobs)
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValidationError(f"workers: {workers!r}, expected a positive integer")
    bar = tqdm(total=len(jobs), desc=description, unit="ep", file=sys.stderr, disable=not progress, leave=False)
    try:
        if ray_address is not None:  # Ray tasks instead of the pool (demodiffusion_core/interop/ray_tasks.py)
            from demodiffusion_core.interop.ray_tasks import imap_ray

            address = None if ray_address == "local" else ray_address
            for result in imap_ray(fn, jobs, address=address, num_cpus=int(workers), lost=lost):
                bar.update()
                yield result
            return
        if workers == 1 or len(jobs) <= 1:
            for job in jobs:
                result = fn(job)
                bar.update()
                yield result
            return
        context = multiprocessing.get_context("spawn")
        with context.Pool(processes=min(int(workers), len(jobs))) as pool:
            for result in pool.imap(fn, jobs, chunksize=1):
                bar.update()
                yield result
    finally:
        bar.close()


def run_many(
    fn: Callable[[J], R],
    jobs: Sequence[J] | Iterable[J],
    workers: int = 2,
    progress: bool = True,
    *,
    description: str = "episodes",
    ray_address: str | None = None,
    lost: Callable[[J, BaseException], R] | None = None,
) -> list[R]:
    """`[fn(job) for job in jobs]`, on `workers` spawned processes, in job order.

    Args:
        fn: a module-level (picklable) function.
        jobs: picklable arguments, one call each.
        workers: processes; 1 (or a single job) runs in this process, without
            pickling, which also sees tasks registered here at run time. With Ray:
            the CPUs of the local Ray.
        progress: show a tqdm bar on stderr.
        description: the bar's label.
        ray_address: run the jobs as Ray tasks instead: "local" starts a local Ray of
            `workers` CPUs, anything else is the address of a running cluster.
        lost: with Ray, the result of a job whose worker died twice (else it raises).
    """
    return list(imap_many(fn, jobs, workers, progress, description=description, ray_address=ray_address, lost=lost))
