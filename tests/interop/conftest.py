"""Fixtures for the interop tests: a studio data folder with stored rollouts (made by the
real service: simulated demos, kinematic rollouts logged to MCAP), and its LeRobot export
with videos, shared by the round-trip and LeRobot-reader tests."""
from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import pytest

ROLLOUT_TASKS = ("close_laptop", "pick_bear")


@dataclass(frozen=True)
class StoredRollouts:
    """data: the studio's data folder; rollouts: task -> rollout id; demos: task -> demo id."""

    data: Path
    rollouts: dict[str, str]
    demos: dict[str, str]


@pytest.fixture(scope="session")
def stored_rollouts(tmp_path_factory: pytest.TempPathFactory) -> StoredRollouts:
    """One kinematic rollout per task of ROLLOUT_TASKS, stored by the studio service as it
    stores any rollout (rollouts/<id>/rollout.mcap + result.json, demos/<id>/demo.json)."""
    pytest.importorskip("mujoco")
    from server.schemas import RolloutRequest
    from server.service import ServiceConfig, StudioService

    data = tmp_path_factory.mktemp("studio") / "data"
    service = StudioService(ServiceConfig(data_dir=data, seed_examples=False, prefetch_previews=False), policy=None)
    service.start()
    rollouts, demos = {}, {}
    try:
        for task in ROLLOUT_TASKS:
            demos[task] = service.wait_job(service.create_simulated_demo(task, 0).id, timeout=300).result["demo_id"]
            run, rollouts[task] = service.start_rollout(RolloutRequest(demo_id=demos[task], method="kinematic"))
            assert service.wait_job(run.id, timeout=300).state == "succeeded"
    finally:
        service.close()
    return StoredRollouts(data, rollouts, demos)


@pytest.fixture(scope="session")
def rollout_videos_export(stored_rollouts: StoredRollouts, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`export lerobot --data DATA --videos` of the stored rollouts."""
    from app.cli import main

    out = tmp_path_factory.mktemp("rollout-export") / "lr"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["export", "lerobot", "--data", str(stored_rollouts.data), "--out", str(out), "--videos",
                     "--json"]) == 0
    return out
