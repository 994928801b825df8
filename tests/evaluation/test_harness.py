"""Evaluation harness: aggregation, the paper's k rule, the sweep plot, a real run."""
from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.evaluation.eval_plots import plot_success_vs_noise, sweep_curves
from demodiffusion_core.evaluation.harness import EpisodeResult, EvalConfig, summarize


def fake_results(config: EvalConfig, rates: dict) -> list[EpisodeResult]:
    out = []
    for task in config.tasks:
        for method, k in config.settings():
            p = rates[(task, method, k)]
            for g in range(config.seeds):
                for e in range(config.episodes):
                    out.append(EpisodeResult(task, method, k, g, 1000 * g + e, e < round(p * config.episodes), 10, 0.1))
    return out


@pytest.fixture
def report():
    config = EvalConfig(tasks=("a", "b"), noise_levels=(0.2, 0.4), episodes=10, seeds=2)
    rates = {("a", "kinematic", 0.0): 0.5, ("a", "policy", 1.0): 0.0, ("a", "demodiffusion", 0.2): 0.8,
             ("a", "demodiffusion", 0.4): 0.9, ("b", "kinematic", 0.0): 0.3, ("b", "policy", 1.0): 0.4,
             ("b", "demodiffusion", 0.2): 0.7, ("b", "demodiffusion", 0.4): 0.6}
    return summarize(fake_results(config, rates), config, 1.0)


def test_rows_average_over_seed_groups(report) -> None:
    row = next(r for r in report.rows if r["task"] == "a" and r["method"] == "demodiffusion" and r["noise_level"] == 0.2)
    assert row["episodes"] == 20 and row["success_rate"] == pytest.approx(0.8) and row["success_std"] == 0.0
    avg = {(a["method"], a["noise_level"]): a["success_rate"] for a in report.averages()}
    assert avg[("kinematic", 0.0)] == pytest.approx(0.4) and avg[("policy", 1.0)] == pytest.approx(0.2)


def test_paper_rule_against_best_k(report) -> None:
    rule = {r["task"]: r for r in report.paper_rule()}
    # task a: the base policy never succeeds -> k = 0.2 (80%), though 0.4 was better (90%)
    assert rule["a"]["rule_k"] == 0.2 and rule["a"]["rule_success"] == pytest.approx(0.8)
    assert rule["a"]["best_k"] == 0.4 and rule["a"]["best_success"] == pytest.approx(0.9)
    # task b: the base policy succeeds sometimes -> k = 0.4
    assert rule["b"]["rule_k"] == 0.4 and rule["b"]["best_k"] == 0.2


def test_sweep_plot(report, tmp_path) -> None:
    curves = sweep_curves(list(report.rows))
    k, m, _ = curves["a"]
    np.testing.assert_allclose(k, [0.0, 0.2, 0.4, 1.0])
    np.testing.assert_allclose(m, [0.5, 0.8, 0.9, 0.0])
    path = plot_success_vs_noise(list(report.rows), tmp_path / "sweep.png")
    assert path.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("kwargs, match", [(dict(episodes=0), "episodes"), (dict(methods=("magic",)), "method"),
                                           (dict(noise_levels=(1.0,)), "0 < k < 1"), (dict(draws=0), "draws"),
                                           (dict(open_loop=0), "open_loop")])
def test_bad_configs(kwargs, match) -> None:
    with pytest.raises(ValidationError, match=match):
        EvalConfig(tasks=("a",), **kwargs)


def test_eval_cli_kinematic_runs_for_real(capsys, tmp_path) -> None:
    code = main(["eval", "--tasks", "pick_bear", "--methods", "kinematic", "--episodes", "1", "--seeds", "1",
                 "--workers", "1", "--open-loop", "1", "--out", str(tmp_path / "res"), "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    (row,) = out["results"]
    assert {"task", "method", "noise_level", "episodes", "success_rate"} <= set(row)
    assert row["method"] == "kinematic" and row["noise_level"] == 0.0 and row["episodes"] == 1
    assert (tmp_path / "res" / "results.csv").is_file() and (tmp_path / "res" / "episodes.csv").is_file()
    assert json.loads((tmp_path / "res" / "results.json").read_text())["config"]["open_loop"] == 1


def test_eval_job_runs_with_the_configs_draws(monkeypatch) -> None:
    """An evaluation's `draws` reaches the executor of each episode (and is recorded in the
    report's config, which results.json writes whole)."""
    from demodiffusion_core.evaluation import harness

    seen = []

    def fake_execute(env, demo, config, policy):
        seen.append((config.method, config.draws))
        raise RuntimeError("stop here")

    monkeypatch.setattr(harness, "execute", fake_execute)
    monkeypatch.setattr("demodiffusion_core.policy.remote.open_policy", lambda checkpoint: None)
    demo = harness.task_demo("pick_bear")
    job = harness.EvalJob("pick_bear", "demodiffusion", 0.2, 0, 5, demo, None, 0, 0.0, 8, 3)
    result = harness.run_job(job)
    assert seen == [("demodiffusion", 3)] and "stop here" in result.error
    assert EvalConfig(tasks=("a",), draws=3).__dict__["draws"] == 3


def test_eval_cli_unknown_task(capsys) -> None:
    assert main(["eval", "--tasks", "fly_to_the_moon", "--methods", "kinematic"]) == 2
    assert "unknown fly_to_the_moon" in capsys.readouterr().err
