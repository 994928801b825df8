"""The job runner: lanes run one job at a time in order, cancellation (queued and
running, cooperative), failures recorded, restarts mark interrupted jobs failed; and a
real rollout cancelled mid-run leaves a cancelled rollout with a readable MCAP."""
from __future__ import annotations

import threading
import time

import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.logs.rollout_log import read_rollout_log
from server.errors import ConflictError
from server.jobs import JobRunner
from server.schemas import RolloutRequest
from server.storage import Storage


@pytest.fixture
def runner(tmp_path):
    storage = Storage(tmp_path / "data")
    storage.open()
    jobs = JobRunner(storage, progress_interval_s=0.0)
    jobs.start()
    yield jobs
    jobs.stop()
    storage.close()


def test_one_job_at_a_time_per_lane_in_order(runner) -> None:
    spans: dict[str, tuple[float, float]] = {}
    other_started = threading.Event()

    def work(name: str, seconds: float):
        def fn(ctx) -> dict:
            start = time.monotonic()
            if name == "other":
                other_started.set()
            time.sleep(seconds)
            spans[name] = (start, time.monotonic())
            return {"name": name}
        return fn

    a = runner.submit("rollout", work("a", 0.3), lane="robot:sim")
    b = runner.submit("rollout", work("b", 0.1), lane="robot:sim")
    other = runner.submit("eval", work("other", 0.0), lane="general")
    assert other_started.wait(2.0)  # another lane is not blocked by the robot's queue
    assert runner.get(b.id).state == "queued"
    assert runner.wait(a.id).state == "succeeded" and runner.wait(b.id).result == {"name": "b"}
    assert spans["a"][1] <= spans["b"][0], "the second rollout started before the first ended"
    assert spans["other"][0] < spans["a"][1]
    assert runner.get(other.id).state == "succeeded"


def test_cancel_running_job_is_cooperative(runner) -> None:
    started = threading.Event()

    def fn(ctx) -> dict:
        started.set()
        for i in range(1000):
            ctx.check_cancelled()
            ctx.progress(i / 1000)
            time.sleep(0.01)
        return {}

    job = runner.submit("rollout", fn, lane="robot:sim")
    assert started.wait(2.0)
    time.sleep(0.05)
    assert runner.cancel(job.id).state == "running"  # cancellation requested, not yet seen
    done = runner.wait(job.id, timeout=5)
    assert done.state == "cancelled" and 0 < done.progress < 1
    with pytest.raises(ConflictError, match="already cancelled"):
        runner.cancel(job.id)


def test_cancel_queued_job_never_runs(runner) -> None:
    release = threading.Event()
    ran = []
    first = runner.submit("rollout", lambda ctx: release.wait(5) and {}, lane="robot:sim")
    second = runner.submit("rollout", lambda ctx: ran.append(1), lane="robot:sim")
    assert runner.cancel(second.id).state == "cancelled"
    release.set()
    assert runner.wait(first.id).state == "succeeded"
    time.sleep(0.1)
    assert runner.get(second.id).state == "cancelled" and ran == []


def test_failures_are_recorded_and_the_worker_survives(runner) -> None:
    def bad_input(ctx):
        raise ValidationError("trim: expected at least 2 frames")

    def bug(ctx):
        raise KeyError("oops")

    a = runner.submit("process-demo", bad_input)
    b = runner.submit("process-demo", bug)
    c = runner.submit("process-demo", lambda ctx: {"ok": True})
    assert runner.wait(a.id).error == "trim: expected at least 2 frames"
    assert runner.wait(b.id).error == "KeyError: 'oops'" and runner.get(b.id).state == "failed"
    assert runner.wait(c.id).result == {"ok": True}


def test_restart_marks_interrupted_jobs_failed(tmp_path) -> None:
    storage = Storage(tmp_path / "data")
    storage.open()
    first = JobRunner(storage)
    first.start()
    block = threading.Event()
    running = first.submit("rollout", lambda ctx: block.wait(10) and {}, lane="robot:sim")
    queued = first.submit("rollout", lambda ctx: {}, lane="robot:sim")
    deadline = time.monotonic() + 5
    while first.get(running.id).state != "running" and time.monotonic() < deadline:
        time.sleep(0.01)
    # The process "dies": its rows stay as they were. A new runner on the same index:
    storage2 = Storage(tmp_path / "data")
    storage2.open()
    second = JobRunner(storage2)
    assert sorted(second.start()) == sorted([running.id, queued.id])
    for job_id, was in ((running.id, "running"), (queued.id, "queued")):
        info = second.get(job_id)
        assert info.state == "failed" and info.error == f"interrupted: the server stopped while this job was {was}"
    block.set()
    first.stop()
    second.stop()
    storage.close()
    storage2.close()


def test_progress_stays_in_unit_interval(runner) -> None:
    def fn(ctx):
        ctx.progress(-3.0, "below")
        assert runner.get(ctx.job_id).progress == 0.0
        ctx.progress(7.0, "above")
        assert runner.get(ctx.job_id).progress == 1.0
        return {}

    assert runner.wait(runner.submit("eval", fn).id).state == "succeeded"


def test_rollout_cancelled_mid_run_keeps_a_readable_log(make_service, release_bytes) -> None:
    service = make_service()
    demo = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop")
    job, rollout_id = service.start_rollout(RolloutRequest(demo_id=demo.id, method="demodiffusion", noise_level=0.4))
    second, second_id = service.start_rollout(RolloutRequest(demo_id=demo.id, method="kinematic"))
    deadline = time.monotonic() + 60
    while service.get_job(job.id).progress < 0.1 and time.monotonic() < deadline:
        assert service.get_job(second.id).state == "queued"  # one rollout at a time on the robot
        time.sleep(0.02)
    assert service.rollout_frame(rollout_id).shape == (240, 320, 3)
    service.cancel_job(job.id)
    assert service.wait_job(job.id).state == "cancelled"
    rollout = service.get_rollout(rollout_id)
    assert rollout.state == "cancelled" and rollout.success is None and rollout.mcap_bytes > 0
    log = read_rollout_log(service.rollout_mcap_path(rollout_id))
    assert log.result is None and "Cancelled" in log.aborted and 0 < log.steps < 281  # closed, marked aborted
    assert log.rollout.demo_id == demo.id and log.rollout.noise_level == 0.4
    service.cancel_job(second.id)
    assert service.wait_job(second.id).state == "cancelled"
    assert service.get_rollout(second_id).state == "cancelled"


def test_restart_marks_interrupted_rollouts_failed(make_service, release_bytes, tmp_path) -> None:
    service = make_service()
    demo = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop")
    service.storage.put("rollouts", "roll-0123456789ab",
                        {"id": "roll-0123456789ab", "demo_id": demo.id, "method": "kinematic", "noise_level": 0.0,
                         "seed": 0, "robot": "sim", "state": "running", "job_id": "job-0123456789ab",
                         "created_at": "2026-01-01T00:00:00+00:00"}, state="running")
    data_dir = service.storage.data_dir
    service.close()
    again = make_service(data_dir=data_dir)
    info = again.get_rollout("roll-0123456789ab")
    assert info.state == "failed" and "interrupted" in info.error
