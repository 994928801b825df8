"""Run independent jobs as Ray tasks: one episode per task, on a local Ray or a cluster.

`imap_ray(fn, jobs, address=..., num_cpus=...)` yields `fn(job)` in job order, like
`sim.episodes.imap_many`'s process pool (the backend it is chosen from). Each job is one
Ray task with `max_retries=1`: a worker process that dies (killed, out of memory, a
crashed node) costs only its job, which Ray runs once more; if that dies too,
`lost(job, error)` makes the job's result (a failed episode naming the error) instead
of ending the run. Exceptions raised by `fn` itself are not retried (they are the job's
result to report, and `fn` turns them into failed episodes itself).

Plain `ray` (not `ray[default]`, which lifts protobuf to 7 and breaks MediaPipe). With
`address=None` a local Ray of `num_cpus` CPUs is started and shut down afterwards;
otherwise `ray.init(address)` joins a running cluster (e.g. "ray://head:10001" or
"auto"), whose workers must have this project installed (the same versions: the lock
file, README "Updating the lock").
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from typing import TypeVar

J = TypeVar("J")
R = TypeVar("R")


def imap_ray(
    fn: Callable[[J], R],
    jobs: Sequence[J],
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    lost: Callable[[J, BaseException], R] | None = None,
) -> Iterator[R]:
    """Yield `fn(job)` for each job, in job order, computed as Ray tasks (see the module docstring)."""
    import ray
    from ray.exceptions import RayError, RayTaskError, TaskCancelledError

    started = False
    if not ray.is_initialized():
        # local workers are processes started by this one's raylet: they import the project from here
        os.environ.setdefault("MUJOCO_GL", "egl")
        kwargs = {"address": address, "log_to_driver": False, "include_dashboard": False}
        if address is None:
            kwargs["num_cpus"] = num_cpus
        ray.init(**kwargs)
        started = True
    try:
        task = ray.remote(max_retries=1, retry_exceptions=False, num_cpus=1)(fn)
        refs = [task.remote(job) for job in jobs]
        try:
            for job, ref in zip(jobs, refs):
                try:
                    yield ray.get(ref)
                except (TaskCancelledError, RayTaskError):  # cancelled, or `fn` itself raised: not a lost worker
                    raise
                except RayError as exc:  # the worker died twice (or its node went away)
                    if lost is None:
                        raise
                    yield lost(job, exc)
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)
    finally:
        if started:
            ray.shutdown()
