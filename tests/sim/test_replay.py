"""Open-loop replay of synthetic human demos (the kinematic-retargeting baseline).

Measured here (clean capture, nominal scene, demo seed 0): banana_on_plate and
close_laptop succeed with TCP tracking errors of median < 0.1 mm, max 0.1 mm
(banana) and 2.5 mm (laptop: the fingers press on the lid); the bound checked is
max < 10 mm, median < 1 mm. With a zero tool offset (the TCP at the wrist, as in
the paper) the banana pick closes the gripper about 12 cm above the banana and
fails.
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from app.cli import main  # first: it selects headless EGL before mujoco is imported
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.sim.episodes import episode_seed_sequence
from demodiffusion_core.sim.human import HumanDemoParams, synthesize_demo
from demodiffusion_core.sim.replay import ReplayResult, replay_open_loop, replay_report
from demodiffusion_core.sim.task import OBJECT_STATE_DIM
from demodiffusion_core.sim.tasks import make_task
from demodiffusion_core.types import RetargetParams

#: The robot-plan human (the expert's plan with a hand): the replay machinery is checked
#: on a demo that kinematic retargeting can replay exactly. The default person is
#: measured in docs/human-model.md, not pinned here.
CLEAN = HumanDemoParams(strategy="robot_plan").clean()


@pytest.fixture(scope="module")
def solver() -> IKSolver:
    return IKSolver()


@pytest.fixture(scope="module")
def banana_demo():
    task = make_task("banana_on_plate")
    return task, synthesize_demo(task, CLEAN, np.random.default_rng(episode_seed_sequence(task.name, 0, "human")))


def matched(params: HumanDemoParams = CLEAN) -> RetargetParams:
    return RetargetParams(tool_offset=tuple(params.grasp_point()))


def test_clean_demos_replay_successfully_in_their_nominal_scene(solver, banana_demo) -> None:
    task, demo = banana_demo
    result = replay_open_loop(task, demo.hand, demo.layout, matched(), solver=solver)
    assert isinstance(result, ReplayResult)
    assert result.success
    assert result.steps == demo.num_frames - 1
    assert result.tracking_error.shape == (result.steps,)
    assert result.tcp_path.shape == (result.steps + 1, 3)
    assert result.final_object_state.shape == (OBJECT_STATE_DIM,)
    assert result.max_tracking_error_m < 0.010 and result.median_tracking_error_m < 0.001
    diag = result.diagnostics()
    assert diag["object_max_rise_m"] > 0.10  # it was carried, not pushed

    rows = replay_report(["close_laptop"], [0], CLEAN, solver=solver)
    assert len(rows) == 1 and rows[0]["success"]
    assert rows[0]["max_tracking_error_mm"] < 10.0 and rows[0]["median_tracking_error_mm"] < 1.0
    assert rows[0]["diagnostics"]["articulation_final_deg"] < 10.0


def test_zero_tool_offset_puts_the_tcp_at_the_wrist_and_the_pick_fails(solver, banana_demo) -> None:
    task, demo = banana_demo
    result = replay_open_loop(task, demo.hand, demo.layout, RetargetParams(), solver=solver)
    assert not result.success
    diag = result.diagnostics()
    # The gripper closes on air ~12 cm above the grasp: the banana never rises.
    assert diag["object_max_rise_m"] < 0.01
    assert diag["min_opening_while_closed"] < 0.05
    lowest_zero = result.tcp_path[:, 2].min()
    matched_result = replay_open_loop(task, demo.hand, demo.layout, matched(), solver=solver)
    assert lowest_zero - matched_result.tcp_path[:, 2].min() == pytest.approx(CLEAN.wrist_back, abs=0.02)


def test_a_single_frame_demo_is_rejected(solver, banana_demo) -> None:
    task, demo = banana_demo
    short = dataclasses.replace(demo.hand, keypoints=demo.hand.keypoints[:1], valid=demo.hand.valid[:1],
                                timestamps=demo.hand.timestamps[:1], confidence=demo.hand.confidence[:1])
    with pytest.raises(ValueError, match="at least 2"):
        replay_open_loop(task, short, demo.layout, matched(), solver=solver)


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_cli_replay_json_keys(capsys) -> None:
    rc, out, _ = run_cli(capsys, "sim", "replay", "--task", "drag_basket", "--seed", "0", "--strategy", "robot_plan",
                         "--json")
    assert rc == 0 and out.count("\n") == 1
    r = json.loads(out)
    assert {"seed", "clean", "placement_noise_m", "placement_spread", "results", "success_rate", "seconds"} <= set(r)
    assert r["clean"] is True and r["placement_spread"] == 0.0
    (row,) = r["results"]
    assert {"task", "success", "steps", "max_tracking_error_mm", "median_tracking_error_mm", "final_object_state",
            "diagnostics"} <= set(row)
    assert row["task"] == "drag_basket" and row["success"] is True and r["success_rate"] == 1.0


@pytest.mark.parametrize("args, needle", [
    (("--task", "no_such_task"), "no_such_task"),
    (("--task", "drag_basket", "--placement-noise", "-0.01"), "--placement-noise"),
])
def test_cli_replay_bad_input_exits_2(capsys, args, needle) -> None:
    rc, out, err = run_cli(capsys, "sim", "replay", *args)
    assert rc == 2 and out == ""
    assert needle in err.strip().splitlines()[-1]
