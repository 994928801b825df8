"""Shared fixtures: where the real release demo lives.

The real demo is "real input nobody here produced" (DESIGN.md section 8). CI checks
out `../shared` beside the clone; without it we fall back to the bundled copy, which
`tests/hand/test_io.py` proves byte-identical whenever the shared file is present.
"""
from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DEMO = (
    REPO_ROOT / ".." / "shared" / "data" / "demodiffusion_release" / "closelaptop_traj0"
    / "righthand_3d_keypoints.npy"
).resolve()
BUNDLED_DEMO = REPO_ROOT / "demodiffusion_core" / "data" / "closelaptop_righthand_3d_keypoints.npy"

#: What the release README says about the demo.
REAL_DEMO_FRAMES = 282


@pytest.fixture(scope="session")
def real_demo_path() -> Path:
    """The authors' right-hand demo: the shared original, else the bundled copy."""
    for path in (SHARED_DEMO, BUNDLED_DEMO):
        if path.is_file():
            return path
    pytest.fail(f"real demo not found at {SHARED_DEMO} nor {BUNDLED_DEMO}")


@pytest.fixture(scope="session")
def shared_demo_path() -> Path:
    """The shared original only; skips when ../shared is not beside the clone."""
    if not SHARED_DEMO.is_file():
        pytest.skip(f"shared release data not present at {SHARED_DEMO}")
    return SHARED_DEMO


@pytest.fixture(scope="session")
def bundled_demo_path() -> Path:
    return BUNDLED_DEMO


def clean_human_demo(task_name: str, solver=None):  # noqa: ANN001, ANN201
    """(task, human, robot demo): the task's robot-plan synthetic human (the expert's plan
    with a hand attached, `strategy="robot_plan"`) with perfect capture (seed 0),
    retargeted with the tool offset that recovers its grasp point: a demo the executor
    can replay exactly. The default human (a person, issue 12) is not that."""
    import numpy as np

    from demodiffusion_core.demo import retarget_to_robot
    from demodiffusion_core.sim.human import HumanDemoParams, synthesize_demo
    from demodiffusion_core.sim.tasks import make_task
    from demodiffusion_core.types import RetargetParams

    task = make_task(task_name)
    params = HumanDemoParams(strategy="robot_plan").clean()
    human = synthesize_demo(task, params, np.random.default_rng(0))
    demo = retarget_to_robot(human.hand, RetargetParams(tool_offset=tuple(params.grasp_point())), solver)
    return task, human, demo
