"""Fixtures for the studio service and API tests: a temp data folder, a tiny injected
policy (random weights; fast), the real release demo, and a snapshot of everything
stored (files + index rows) to prove that a refused request changed nothing."""
from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import torch

from demodiffusion_core.policy.config import get_config
from demodiffusion_core.policy.normalizer import Normalizer
from demodiffusion_core.policy.policy import DiffusionPolicy
from demodiffusion_core.robot.model import PandaModel
from demodiffusion_core.sim.tasks import TASK_CLASSES
from server.service import ServiceConfig, StudioService
from tests.policy.conftest import HashingEncoder


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_policy() -> DiffusionPolicy:
    """An untrained tiny DDIM policy with embeddings for every task prompt (no encoder
    load); the action normalizer spans the Panda's velocity limits."""
    torch.manual_seed(0)
    vmax = PandaModel().limits.velocity
    prompts = [c.prompt for c in TASK_CLASSES.values()]
    embeddings = dict(zip(prompts, HashingEncoder().encode(prompts)))
    policy = DiffusionPolicy(get_config("tiny"), Normalizer(np.zeros(28), np.ones(28)),
                             Normalizer(np.r_[np.zeros(7), 0.5], np.r_[vmax, 0.5]), embeddings)
    return policy.eval()


@pytest.fixture(scope="session")
def release_bytes(real_demo_path: Path) -> bytes:
    return real_demo_path.read_bytes()


@pytest.fixture
def make_service(tmp_path, tiny_policy):
    """Factory: a started service on tmp_path/data (tiny policy unless `bundled=True`)."""
    made = []

    def make(*, bundled: bool = False, data_dir: Path | None = None, **config) -> StudioService:
        config.setdefault("seed_examples", False)
        service = StudioService(ServiceConfig(data_dir=data_dir or tmp_path / "data", **config),
                                policy=None if bundled else tiny_policy)
        service.start()
        made.append(service)
        return service

    yield make
    for service in made:
        service.close()


@pytest.fixture
def service(make_service) -> StudioService:
    return make_service()


@pytest.fixture
def client(service):
    from fastapi.testclient import TestClient

    from server.api import create_app

    with TestClient(create_app(service, token=None)) as c:
        yield c


def snapshot(data_dir: Path) -> dict:
    """Every stored file (path -> sha256; the SQLite files excluded) and every index row."""
    files = {}
    for path in sorted(data_dir.rglob("*")):
        if path.is_file() and not path.name.startswith("index.sqlite"):
            files[str(path.relative_to(data_dir))] = hashlib.sha256(path.read_bytes()).hexdigest()
        elif path.is_dir():
            files[str(path.relative_to(data_dir)) + "/"] = "dir"
    db = sqlite3.connect(data_dir / "index.sqlite")
    try:
        rows = {t: db.execute(f"SELECT id, state, data FROM {t} ORDER BY id").fetchall()
                for t in ("demos", "rollouts", "rigs", "jobs")}
    finally:
        db.close()
    return {"files": files, "index": rows}
