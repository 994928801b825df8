"""Background jobs: thread workers, state persisted in the SQLite index.

A job is a function `fn(ctx) -> dict | None` submitted to a *lane*. Each lane has one
worker thread and a FIFO queue, so the jobs of a lane run one at a time in order:
every robot has its own lane ("robot:sim"): one rollout at a time per robot, the
others queue. Other work shares the "general" lane.

State, progress in [0, 1], message, error and result are written to the index as they
change (progress at most every `progress_interval_s`). Cancelling is cooperative: a
queued job is marked cancelled and never starts; a running job's `ctx.check_cancelled()`
raises `Cancelled` (the rollout calls it on every control step). A process that stops
with jobs queued or running leaves them in the index; `JobRunner.start` marks them
failed, with a message, before any worker starts.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

JobFn = Callable[["JobContext"], "dict | None"]

from demodiffusion_core.errors import DemoDiffusionError
from server.errors import Cancelled, ConflictError, ServiceError
from server.schemas import JobInfo
from server.storage import TERMINAL_STATES, Storage, now_iso

log = logging.getLogger(__name__)
GENERAL_LANE = "general"


@dataclass
class JobContext:
    """Handed to a running job: report progress, check for cancellation."""

    job_id: str
    runner: "JobRunner"
    cancel_event: threading.Event = field(default_factory=threading.Event)
    on_skip: Callable[[], None] | None = None
    _last_write: float = 0.0

    @property
    def cancelled(self) -> bool:
        return self.cancel_event.is_set()

    def check_cancelled(self) -> None:
        """Raise `Cancelled` if cancellation was requested."""
        if self.cancel_event.is_set():
            raise Cancelled(f"job {self.job_id} was cancelled")

    def progress(self, fraction: float, message: str | None = None, *, force: bool = False) -> None:
        """Record progress (clipped to [0, 1]); written at most every progress_interval_s."""
        now = time.monotonic()
        if not force and message is None and now - self._last_write < self.runner.progress_interval_s:
            return
        self._last_write = now
        changes: dict = {"progress": float(min(max(fraction, 0.0), 1.0))}
        if message is not None:
            changes["message"] = message
        self.runner._update(self.job_id, **changes)




class JobRunner:
    """Runs jobs on per-lane worker threads.

    Args:
        storage: the open index the job rows live in.
        progress_interval_s: minimum seconds between progress writes of one job.
    """

    def __init__(self, storage: Storage, *, progress_interval_s: float = 0.2) -> None:
        self.storage = storage
        self.progress_interval_s = progress_interval_s
        self._lock = threading.Lock()
        self._queues: dict[str, queue.Queue] = {}
        self._threads: dict[str, threading.Thread] = {}
        self._contexts: dict[str, JobContext] = {}
        self._stopping = threading.Event()
        self._started = False

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> list[str]:
        """Mark jobs a previous process left queued or running as failed; returns their ids."""
        failed = []
        for data in self.storage.unfinished("jobs"):
            self._update(data["id"], state="failed",
                         error=f"interrupted: the server stopped while this job was {data['state']}",
                         message="interrupted by a server restart")
            failed.append(data["id"])
        self._started = True
        return failed

    def stop(self, timeout: float = 10.0) -> None:
        """Cancel every job, stop the workers and wait for them (up to `timeout` s each)."""
        self._stopping.set()
        with self._lock:
            contexts = list(self._contexts.values())
            threads = list(self._threads.values())
            queues = list(self._queues.values())
        for ctx in contexts:
            ctx.cancel_event.set()
        for q in queues:
            q.put(None)
        for t in threads:
            t.join(timeout)

    # ------------------------------------------------------------------ jobs

    def submit(self, kind: str, fn: JobFn, *, lane: str = GENERAL_LANE, message: str = "queued",
               job_id: str | None = None, on_skip: Callable[[], None] | None = None) -> JobInfo:
        """Queue `fn` on `lane`; returns the job at once (state "queued"). `on_skip` is
        called if the job is cancelled before it starts (fn then never runs)."""
        if not self._started or self._stopping.is_set():
            raise RuntimeError("the job runner is not running")
        job_id = job_id or self.storage.new_id("jobs")
        stamp = now_iso()
        info = JobInfo(id=job_id, kind=kind, state="queued", progress=0.0, message=message,  # type: ignore[arg-type]
                       created_at=stamp, updated_at=stamp)
        self.storage.put("jobs", job_id, info.model_dump(), state="queued", created_at=stamp)
        ctx = JobContext(job_id, self, on_skip=on_skip)
        with self._lock:
            self._contexts[job_id] = ctx
            self._lane(lane).put((ctx, fn))
        return info

    def get(self, job_id: str) -> JobInfo:
        return JobInfo.model_validate(self.storage.get("jobs", job_id, "job"))

    def list(self) -> list[JobInfo]:
        return [JobInfo.model_validate(d) for d in self.storage.list("jobs")]

    def cancel(self, job_id: str) -> JobInfo:
        """Request cancellation; ConflictError if the job already finished."""
        info = self.get(job_id)
        if info.state in TERMINAL_STATES:
            raise ConflictError(f"job {job_id} already {info.state}; only queued or running jobs can be cancelled")
        with self._lock:
            ctx = self._contexts.get(job_id)
        if ctx is None:  # queued or running in no worker of this process (cannot happen after start())
            return JobInfo.model_validate(self._update(job_id, state="cancelled", message="cancelled"))
        ctx.cancel_event.set()
        if info.state == "queued":
            done = self._update(job_id, state="cancelled", message="cancelled before it started")
            if ctx.on_skip is not None:
                ctx.on_skip()
            return JobInfo.model_validate(done)
        return JobInfo.model_validate(self._update(job_id, message="cancelling"))

    def wait(self, job_id: str, timeout: float = 60.0, poll_s: float = 0.05) -> JobInfo:
        """Block until the job reaches a terminal state (for tests and scripts)."""
        deadline = time.monotonic() + timeout
        while True:
            info = self.get(job_id)
            if info.state in TERMINAL_STATES:
                return info
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {info.state} after {timeout} s")
            time.sleep(poll_s)

    @property
    def running(self) -> int:
        return self.storage.count("jobs", state="running")

    # ------------------------------------------------------------------ internals

    def _update(self, job_id: str, **changes: object) -> dict:
        return self.storage.update("jobs", job_id, updated_at=now_iso(), **changes)

    def _lane(self, lane: str) -> queue.Queue:
        if lane not in self._queues:
            q: queue.Queue = queue.Queue()
            thread = threading.Thread(target=self._work, args=(q,), name=f"jobs-{lane}", daemon=True)
            self._queues[lane], self._threads[lane] = q, thread
            thread.start()
        return self._queues[lane]

    def _work(self, q: queue.Queue) -> None:
        while True:
            item = q.get()
            if item is None:
                return
            ctx, fn = item
            try:
                self._run_one(ctx, fn)
            finally:
                with self._lock:
                    self._contexts.pop(ctx.job_id, None)

    def _run_one(self, ctx: JobContext, fn: JobFn) -> None:
        if ctx.cancelled or self._stopping.is_set():
            if self.get(ctx.job_id).state == "queued":
                self._update(ctx.job_id, state="cancelled", message="cancelled before it started")
                if ctx.on_skip is not None:
                    ctx.on_skip()
            return
        self._update(ctx.job_id, state="running", message="running")
        try:
            result = fn(ctx)
        except Cancelled:
            self._update(ctx.job_id, state="cancelled", message="cancelled")
        except (DemoDiffusionError, ServiceError) as exc:
            self._update(ctx.job_id, state="failed", error=str(exc), message="failed")
        except Exception as exc:  # a job's bug must not kill the worker; it is recorded on the job
            log.exception("job %s failed", ctx.job_id)
            self._update(ctx.job_id, state="failed", error=f"{type(exc).__name__}: {exc}", message="failed")
        else:
            self._update(ctx.job_id, state="succeeded", progress=1.0, message="done", result=result or {})
