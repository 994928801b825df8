"""Fixtures of the teleop tests."""
from __future__ import annotations

import pytest


@pytest.fixture()
def env():
    """The close_laptop task's scene in its nominal layout (the simulated Panda)."""
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task

    task = make_task("close_laptop")
    e = TaskEnv(task, task.nominal_layout())
    yield e
    e.close()
