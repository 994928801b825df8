"""Episodes as Ray tasks (demodiffusion_core/interop/ray_tasks.py via sim.episodes.imap_many):
the same results as the process pool for the same seeds, on a local Ray of 2 CPUs; a dead
worker costs only its episode, retried once; MediaPipe still works beside plain ray."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def local_ray():
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH")) if p)
    ray.init(num_cpus=2, log_to_driver=False, include_dashboard=False)
    yield
    ray.shutdown()


def _die_once(marker: str) -> str:
    """Kills its worker process the first time (the marker file does not exist yet)."""
    path = Path(marker)
    if not path.exists():
        path.write_text("died")
        os._exit(1)
    return f"ran {path.name}"


def _die_always(marker: str) -> str:
    os._exit(1)


@pytest.mark.slow
def test_a_dead_worker_is_retried_once_and_then_costs_only_its_job(local_ray, tmp_path: Path) -> None:
    """Every death starts a fresh worker process (seconds each on 2 loaded cores): kept few."""
    from demodiffusion_core.sim.episodes import run_many

    jobs = [str(tmp_path / f"job{i}") for i in range(2)]
    assert run_many(_die_once, jobs, workers=2, progress=False, ray_address="local") == ["ran job0", "ran job1"]
    lost = run_many(_die_always, [str(tmp_path / "doomed")], workers=2, progress=False, ray_address="local",
                    lost=lambda job, err: f"lost {Path(job).name}: {isinstance(err, ray.exceptions.RayError)}")
    assert lost == ["lost doomed: True"]


@pytest.mark.slow
def test_expert_episodes_identical_to_the_pool(local_ray) -> None:
    from demodiffusion_core.sim.episodes import EpisodeJob, run_job, run_many
    from demodiffusion_core.sim.tasks import make_task

    task = make_task("close_laptop")
    jobs = [EpisodeJob(task, seed, spread=2.0, action_noise_std=0.15 * seed, stream="train") for seed in (0, 1)]
    pool = run_many(run_job, jobs, workers=2, progress=False)
    tasks = run_many(run_job, jobs, workers=2, progress=False, ray_address="local")
    for a, b in zip(pool, tasks):
        assert a.error is None and b.error is None and a.success == b.success
        for name in ("q", "dq", "gripper_opening", "tcp_pose", "object_state", "actions", "executed_actions"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.slow
def test_evaluation_identical_to_the_pool(local_ray) -> None:
    from demodiffusion_core.evaluation.harness import EvalConfig, evaluate

    base = dict(tasks=("close_laptop",), methods=("kinematic",), episodes=2, seeds=1, workers=2)
    pool = evaluate(EvalConfig(**base), progress=False)
    tasks = evaluate(EvalConfig(**base, ray_address="local"), progress=False)
    strip = [(r.task, r.method, r.eval_seed, r.success, r.steps, r.error) for r in pool.episodes]
    assert strip == [(r.task, r.method, r.eval_seed, r.success, r.steps, r.error) for r in tasks.episodes]
    assert pool.rows == tasks.rows


def test_mediapipe_still_runs_beside_plain_ray() -> None:
    """ray[default] would lift protobuf to 7, which breaks MediaPipe; plain ray leaves it."""
    import google.protobuf

    mp = pytest.importorskip("mediapipe")
    assert int(google.protobuf.__version__.split(".")[0]) < 5
    with mp.solutions.hands.Hands(static_image_mode=True, max_num_hands=1) as hands:
        result = hands.process(np.zeros((240, 320, 3), dtype=np.uint8))
    assert result.multi_hand_landmarks is None  # ran its graph: no hand in a black image
