"""bench.compare_results: DemoDiffusion at each run's own k rule, paired by scene."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from bench.compare_results import compare, compare_pooled, identical, open_loop, outcomes, pool, spread

FIELDS = ["task", "method", "noise_level", "seed_group", "eval_seed", "success", "steps", "seconds", "error"]


def _run(folder: Path, rule: dict[str, float], rows: list[tuple[str, str, float, int, bool]]) -> Path:
    folder.mkdir()
    (folder / "results.json").write_text(json.dumps({"paper_rule": [{"task": t, "rule_k": k} for t, k in rule.items()]}))
    with (folder / "episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        for task, method, k, seed, ok in rows:
            w.writerow({"task": task, "method": method, "noise_level": k, "seed_group": 0, "eval_seed": seed,
                        "success": ok, "steps": 10, "seconds": 0.1, "error": ""})
    return folder


def test_rule_k_and_scene_pairing(tmp_path: Path) -> None:
    # A: task "t" uses k = 0.4 by its rule (its 0.2 episodes must be ignored); rows out of seed order.
    a = _run(tmp_path / "a", {"t": 0.4, "u": 0.2}, [
        ("t", "demodiffusion", 0.4, 11, True), ("t", "demodiffusion", 0.4, 10, False),
        ("t", "demodiffusion", 0.2, 10, True), ("t", "demodiffusion", 0.2, 11, True),
        ("u", "demodiffusion", 0.2, 20, True), ("u", "demodiffusion", 0.2, 21, True)])
    b = _run(tmp_path / "b", {"t": 0.2, "u": 0.2}, [
        ("t", "kinematic", 0.0, 10, False), ("t", "kinematic", 0.0, 11, True),
        ("u", "kinematic", 0.0, 20, False), ("u", "kinematic", 0.0, 21, False),
        ("t", "demodiffusion", 0.2, 10, True), ("t", "demodiffusion", 0.2, 11, True),
        ("u", "demodiffusion", 0.2, 20, True), ("u", "demodiffusion", 0.2, 21, False)])
    assert outcomes(a, "demodiffusion", rule=True) == {"t": [False, True], "u": [True, True]}
    r = compare(a, b)
    assert r["a_demodiffusion_rule"] == pytest.approx(0.75)
    # t: identical outcomes per scene (0); u: 1.0 - 0.0 -> average difference 0.5, and every
    # paired resample of t is 0, so the interval is that of u's half: exactly 0.5.
    assert r["minus_b_kinematic"]["difference"] == pytest.approx(0.5)
    assert r["minus_b_kinematic"]["ci95"] == pytest.approx([0.5, 0.5])
    assert r["minus_b_demodiffusion_rule"]["difference"] == pytest.approx(0.75 - 0.75)


def test_pool_reads_the_rule_on_the_pooled_policy(tmp_path: Path) -> None:
    """Task t: its base policy succeeds only in the second run, so pooled it takes k = 0.4
    in both runs' scenes; task u never succeeds alone and takes k = 0.2."""
    def rows(seed: int, policy_t: bool) -> list[tuple[str, str, float, int, bool]]:
        return [("t", "kinematic", 0.0, seed, False), ("t", "policy", 1.0, seed, policy_t),
                ("t", "demodiffusion", 0.2, seed, False), ("t", "demodiffusion", 0.4, seed, True),
                ("u", "kinematic", 0.0, seed, True), ("u", "policy", 1.0, seed, False),
                ("u", "demodiffusion", 0.2, seed, True), ("u", "demodiffusion", 0.4, seed, False)]
    a = _run(tmp_path / "a", {"t": 0.2, "u": 0.2}, rows(10, False))
    b = _run(tmp_path / "b", {"t": 0.4, "u": 0.2}, rows(20, True))
    r = pool([a, b])
    assert r["episodes_per_task"] == 2 and r["rule_k"] == {"t": 0.4, "u": 0.2}
    assert r["policy"]["per_task"] == {"t": 0.5, "u": 0.0}
    assert r["demodiffusion_rule"]["per_task"] == {"t": 1.0, "u": 1.0}
    assert r["kinematic"]["success_rate"] == pytest.approx(0.5)
    # t: 1 - 0 in both scenes, u: 1 - 1: the difference is 0.5 in every resample.
    assert r["demodiffusion_rule_minus_kinematic"] == {"difference": pytest.approx(0.5), "ci95": pytest.approx([0.5, 0.5])}
    assert r["demodiffusion_0.2_minus_kinematic"]["difference"] == pytest.approx(0.0)
    # Per scene: t's rule (0.4) succeeds where kinematic failed twice; u's rule (0.2) keeps
    # both of kinematic's successes; at 0.4 u loses both.
    assert r["demodiffusion_rule_versus_kinematic"] == {
        "rescued": 2, "lost": 0, "scenes": 4, "per_task": {"t": {"rescued": 2, "lost": 0}, "u": {"rescued": 0, "lost": 0}}}
    assert r["demodiffusion_0.4_versus_kinematic"]["per_task"]["u"] == {"rescued": 0, "lost": 2}
    assert r["demodiffusion_0.2_versus_kinematic"]["rescued"] == 0


def _training(tmp_path: Path, name: str, policy_t: bool, refined: tuple[bool, bool, bool, bool]) -> dict:
    """One hand-built "training" pooled on the same two scenes per task (t, u): kinematic
    succeeds on t only; the base policy once on t if `policy_t`; `refined` gives scene 1's
    DemoDiffusion outcomes (t, u at k = 0.2, then at 0.4); scene 2 is fixed."""
    rows = [("t", "kinematic", 0.0, s, True) for s in (1, 2)] + [("u", "kinematic", 0.0, s, False) for s in (1, 2)]
    rows += [("t", "policy", 1.0, 1, policy_t), ("t", "policy", 1.0, 2, False),
             ("u", "policy", 1.0, 1, False), ("u", "policy", 1.0, 2, False)]
    for k, (a, b) in ((0.2, refined[:2]), (0.4, refined[2:])):
        rows += [("t", "demodiffusion", k, 1, a), ("t", "demodiffusion", k, 2, True),
                 ("u", "demodiffusion", k, 1, b), ("u", "demodiffusion", k, 2, False)]
    return pool([_run(tmp_path / name, {"t": 0.2, "u": 0.2}, rows)])


def test_spread_of_trainings_on_the_same_scenes(tmp_path: Path) -> None:
    """Three "trainings" on the same two scenes per task: their reads, mean, sample SD
    (numpy's, ddof 1) and range in points, and which tasks' rule k differ."""
    import numpy as np

    pooled = {"s0": _training(tmp_path, "s0", False, (True, True, True, False)),
              "s1": _training(tmp_path, "s1", True, (True, False, False, False)),
              "s2": _training(tmp_path, "s2", False, (False, False, True, True))}
    r = spread(pooled)
    assert r["trainings"] == ["s0", "s1", "s2"] and r["kinematic"] == pytest.approx(50.0)
    # s1's base policy succeeds once on t, so its rule takes k = 0.4 there.
    assert r["rule_k"]["s1"] == {"t": 0.4, "u": 0.2} and r["rule_k_differs"] == ["t"]
    rule = [100 * pooled[s]["demodiffusion_rule"]["success_rate"] for s in ("s0", "s1", "s2")]
    assert rule == pytest.approx([75.0, 25.0, 25.0])
    assert r["demodiffusion_rule"]["points"] == pytest.approx(dict(zip(["s0", "s1", "s2"], rule)))
    assert r["demodiffusion_rule"]["mean"] == pytest.approx(np.mean(rule))
    assert r["demodiffusion_rule"]["sd"] == pytest.approx(np.std(rule, ddof=1))
    assert r["demodiffusion_rule"]["range"] == pytest.approx(50.0)
    assert r["policy"]["points"] == pytest.approx({"s0": 0.0, "s1": 25.0, "s2": 0.0})
    assert set(r) >= {"demodiffusion_0.2", "demodiffusion_0.4", "demodiffusion_rule_minus_kinematic"}
    assert r["demodiffusion_rule_minus_kinematic"]["points"]["s0"] == pytest.approx(25.0)
    with pytest.raises(ValueError, match="two or more"):
        spread({"s0": pooled["s0"]})
    other = json.loads(json.dumps(pooled["s2"]))
    other["kinematic"]["per_task"]["u"] = 0.5
    with pytest.raises(ValueError, match="other: its kinematic per-task success differs"):
        spread({"s0": pooled["s0"], "other": other})


@pytest.mark.filterwarnings("ignore:Precision loss occurred:RuntimeWarning")  # scipy, on a side with SD 0
def test_recipe_difference_is_students_interval_over_trainings(tmp_path: Path) -> None:
    """Two recipes' trainings on the same scenes: the difference of their means per read
    and its 95 % interval, against scipy's two-sample t test (equal variances)."""
    import numpy as np
    from scipy.stats import ttest_ind

    from bench.compare_results import recipe_difference

    a = {"a0": _training(tmp_path, "a0", False, (True, True, True, True)),
         "a1": _training(tmp_path, "a1", False, (True, False, True, True))}
    b = {"b0": _training(tmp_path, "b0", False, (True, True, True, False)),
         "b1": _training(tmp_path, "b1", True, (True, False, False, False)),
         "b2": _training(tmp_path, "b2", False, (False, False, True, True))}
    r = recipe_difference(a, b)
    assert r["df"] == 3 and r["a"]["trainings"] == ["a0", "a1"] and r["b"]["trainings"] == ["b0", "b1", "b2"]
    checked = 0
    for read in ("demodiffusion_rule", "demodiffusion_0.2", "demodiffusion_0.4", "policy",
                 "demodiffusion_rule_minus_kinematic"):
        va, vb = (list(side[read]["points"].values()) for side in (r["a"], r["b"]))
        got = r[f"{read}_difference"]
        assert got["difference"] == pytest.approx(np.mean(va) - np.mean(vb))
        if np.std(va) + np.std(vb) > 0:
            ci = ttest_ind(va, vb, equal_var=True).confidence_interval(0.95)
            assert got["ci95"] == pytest.approx([ci.low, ci.high])
            checked += 1
    assert checked >= 3
    # a's rule is 75 and 50 %, b's 75, 25 and 25 % (the spread test's).
    assert r["demodiffusion_rule_difference"]["difference"] == pytest.approx(100 * (0.625 - 5 / 12))
    with pytest.raises(ValueError, match="a0: a training named in both"):
        recipe_difference(a, {"a0": b["b0"], "b1": b["b1"]})
    with pytest.raises(ValueError, match="two or more"):
        recipe_difference(a, {"b0": b["b0"]})
    other = json.loads(json.dumps(b["b2"]))
    other["kinematic"]["per_task"]["u"] = 0.5
    with pytest.raises(ValueError, match="its kinematic per-task success differs"):
        recipe_difference(a, {"b0": b["b0"], "b2": other})


def test_spread_plot_draws_each_priors_average_per_read(tmp_path: Path) -> None:
    from demodiffusion_core.evaluation.eval_plots import PRIOR_COLOURS, plot_spread, spread_points

    rows = [("t", "kinematic", 0.0, 1, True), ("t", "policy", 1.0, 1, False), ("t", "demodiffusion", 0.2, 1, True),
            ("u", "kinematic", 0.0, 1, False), ("u", "policy", 1.0, 1, True), ("u", "demodiffusion", 0.2, 1, False),
            ("u", "demodiffusion", 0.4, 1, True), ("t", "demodiffusion", 0.4, 1, False)]
    a = pool([_run(tmp_path / "a", {"t": 0.2, "u": 0.4}, rows)])
    b = json.loads(json.dumps(a))
    b["demodiffusion_rule"].update(success_rate=0.25, ci95=[0.0, 0.5])
    points = spread_points({"A": a, "B": b})
    assert [label for label, _ in points.values()] == ["base policy", "k = 0.2", "k = 0.4", "paper's rule"]
    by_label = {label: by_prior for label, by_prior in points.values()}
    assert by_label["base policy"]["A"][0] == pytest.approx(50.0) and by_label["k = 0.2"]["B"][0] == pytest.approx(50.0)
    assert by_label["paper's rule"]["A"][0] == pytest.approx(100.0) and by_label["paper's rule"]["B"][0] == pytest.approx(25.0)
    assert list(points) == ["policy", "demodiffusion_0.2", "demodiffusion_0.4", "demodiffusion_rule"]  # spread's names
    del b["demodiffusion"]["0.4"]
    assert "demodiffusion_0.4" not in spread_points({"A": a, "B": b})  # only the reads every prior has
    assert "C7" not in PRIOR_COLOURS  # kinematic's grey is never a prior's
    path = plot_spread({"A": a, "B": b}, tmp_path / "s.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="no prior"):
        plot_spread({}, tmp_path / "none.png")


def test_pooled_priors_plot_draws_each_priors_pooled_rates(tmp_path: Path) -> None:
    """The bars are the pooled per-task rates (%) and their average, kinematic once."""
    from demodiffusion_core.evaluation.eval_plots import plot_pooled_priors, pooled_bar_values

    rows = [("t", "kinematic", 0.0, 1, True), ("t", "policy", 1.0, 1, False), ("t", "demodiffusion", 0.2, 1, True),
            ("u", "kinematic", 0.0, 1, False), ("u", "policy", 1.0, 1, True), ("u", "demodiffusion", 0.4, 1, True),
            ("u", "demodiffusion", 0.2, 1, False), ("t", "demodiffusion", 0.4, 1, False)]
    a = pool([_run(tmp_path / "a", {"t": 0.2, "u": 0.4}, rows)])
    values = pooled_bar_values({"A": a, "B": a}, ["t", "u"])
    assert list(values) == ["kinematic", "A / base policy", "A / DemoDiffusion (paper's k)", "B / base policy",
                            "B / DemoDiffusion (paper's k)"]
    assert values["kinematic"].tolist() == [100.0, 0.0, 50.0]
    assert values["A / base policy"].tolist() == [0.0, 100.0, 50.0]
    assert values["A / DemoDiffusion (paper's k)"].tolist() == [100.0, 100.0, 100.0]  # t at 0.2, u at 0.4
    path = plot_pooled_priors({"A": a}, tmp_path / "p.png")
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_transitions_plot_draws_rescued_up_and_lost_down(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from demodiffusion_core.evaluation.eval_plots import plot_transitions, transition_keys

    rows = [("t", "kinematic", 0.0, 1, True), ("t", "policy", 1.0, 1, False), ("t", "demodiffusion", 0.2, 1, False),
            ("t", "demodiffusion", 0.4, 1, True), ("u", "kinematic", 0.0, 1, False), ("u", "policy", 1.0, 1, False),
            ("u", "demodiffusion", 0.2, 1, True), ("u", "demodiffusion", 0.4, 1, False)]
    summary = pool([_run(tmp_path / "a", {"t": 0.2, "u": 0.2}, rows)])
    assert transition_keys(summary) == ["demodiffusion_0.2_versus_kinematic", "demodiffusion_0.4_versus_kinematic",
                                        "demodiffusion_rule_versus_kinematic"]
    assert summary["demodiffusion_0.2_versus_kinematic"]["per_task"] == {"t": {"rescued": 0, "lost": 1},
                                                                         "u": {"rescued": 1, "lost": 0}}
    import matplotlib.pyplot as plt

    drawn = {}
    original = plt.Axes.bar

    def spy(self, x, height, *args, **kwargs):
        drawn.setdefault(kwargs.get("color"), []).append(list(height))
        return original(self, x, height, *args, **kwargs)

    monkeypatch.setattr(plt.Axes, "bar", spy)
    path = plot_transitions(summary, tmp_path / "t.png")
    assert path.read_bytes()[:4] == b"\x89PNG"
    assert drawn["C0"] == [[0, 1], [-1, 0]]  # k = 0.2: t lost one scene (down), u rescued one (up)


def test_two_priors_pooled_each_with_its_own_rule(tmp_path: Path) -> None:
    """Prior A's base policy succeeds on t in its second set (pooled k = 0.4 for t), prior
    B's never (k = 0.2); the paired difference of their rule outcomes is exact here."""
    def rows(seed: int, policy_t: bool, dd: dict[float, bool]) -> list[tuple[str, str, float, int, bool]]:
        return [("t", "kinematic", 0.0, seed, False), ("t", "policy", 1.0, seed, policy_t),
                ("t", "demodiffusion", 0.2, seed, dd[0.2]), ("t", "demodiffusion", 0.4, seed, dd[0.4])]
    a = [_run(tmp_path / "a1", {"t": 0.2}, rows(10, False, {0.2: False, 0.4: True})),
         _run(tmp_path / "a2", {"t": 0.4}, rows(20, True, {0.2: False, 0.4: True}))]
    b = [_run(tmp_path / "b1", {"t": 0.2}, rows(10, False, {0.2: False, 0.4: True})),
         _run(tmp_path / "b2", {"t": 0.2}, rows(20, False, {0.2: True, 0.4: True}))]
    r = compare_pooled(a, b)
    assert r["a_rule_k"] == {"t": 0.4} and r["b_rule_k"] == {"t": 0.2}
    # A at 0.4: [True, True]; B at 0.2: [False, True] -> +0.5; kinematic [False, False] -> +1.0.
    assert r["a_minus_b_demodiffusion_rule"]["difference"] == pytest.approx(0.5)
    assert r["a_rule_minus_kinematic"]["difference"] == pytest.approx(1.0)
    assert r["a_rule_minus_kinematic"]["ci95"] == pytest.approx([1.0, 1.0])
    with pytest.raises(ValueError, match="same scene sets"):
        compare_pooled(a, b[:1])
    other = _run(tmp_path / "other", {"t": 0.2}, [("t", "kinematic", 0.0, 20, True)] + rows(20, False, {0.2: True, 0.4: True})[1:])
    with pytest.raises(ValueError, match="kinematic outcomes differ"):
        compare_pooled(a, [b[0], other])


def test_refinement_variants_of_one_prior_share_its_rule(tmp_path: Path) -> None:
    """--same-prior: B (e.g. eval --draws 8) has no base-policy rows; both sides take A's rule
    (t: k = 0.4, as A's base policy succeeds once), and the per-k differences pair by scene."""
    a = [_run(tmp_path / "a", {"t": 0.4}, [("t", "kinematic", 0.0, 10, False), ("t", "policy", 1.0, 10, True),
                                           ("t", "kinematic", 0.0, 11, True), ("t", "policy", 1.0, 11, False),
                                           ("t", "demodiffusion", 0.2, 10, False), ("t", "demodiffusion", 0.2, 11, True),
                                           ("t", "demodiffusion", 0.4, 10, False), ("t", "demodiffusion", 0.4, 11, False)])]
    b = [_run(tmp_path / "b", {"t": 0.2}, [("t", "kinematic", 0.0, 10, False), ("t", "kinematic", 0.0, 11, True),
                                           ("t", "demodiffusion", 0.2, 10, True), ("t", "demodiffusion", 0.2, 11, True),
                                           ("t", "demodiffusion", 0.4, 10, True), ("t", "demodiffusion", 0.4, 11, True)])]
    with pytest.raises(ValueError, match="same-prior"):
        compare_pooled(a, b)
    with pytest.raises(ValueError, match="base-policy"):
        pool(b)
    with pytest.raises(ValueError, match="first side"):
        compare_pooled(b, a)
    with pytest.raises(ValueError, match="neither side"):
        compare_pooled(b, b, same_prior=True)
    flipped = compare_pooled(b, a, same_prior=True)  # the rule is read on whichever side has the base policy
    assert flipped["a_rule_k"] == {"t": 0.4} and flipped["a_minus_b_demodiffusion_rule"]["difference"] == pytest.approx(1.0)
    assert flipped["a_rule_versus_b_rule"]["rescued"] == 2
    r = compare_pooled(a, b, same_prior=True)
    assert r["b_rule_k"] == {"t": 0.4} and r["same_prior"]
    assert r["a_minus_b_demodiffusion_rule"]["difference"] == pytest.approx(-1.0)  # A 0.4: [F, F]; B 0.4: [T, T]
    assert r["a_minus_b_demodiffusion_0.2"]["difference"] == pytest.approx(-0.5)
    assert r["a_rule_versus_b_rule"] == {"rescued": 0, "lost": 2, "scenes": 2, "per_task": {"t": {"rescued": 0, "lost": 2}}}


def test_a_variant_on_another_executor_keeps_its_own_kinematic_baseline(tmp_path: Path) -> None:
    """--same-prior with sides run at different --open-loop (amendment 8): the kinematic
    outcomes may differ; the first side's rule is read against both kinematic baselines and
    the better baseline, and the two kinematic baselines against each other."""
    a = [_run(tmp_path / "a", {"t": 0.2}, [("t", "kinematic", 0.0, 10, True), ("t", "kinematic", 0.0, 11, True),
                                           ("t", "demodiffusion", 0.2, 10, True), ("t", "demodiffusion", 0.2, 11, False)])]
    b = [_run(tmp_path / "b", {"t": 0.2}, [("t", "kinematic", 0.0, 10, False), ("t", "kinematic", 0.0, 11, False),
                                           ("t", "policy", 1.0, 10, False), ("t", "policy", 1.0, 11, False),
                                           ("t", "demodiffusion", 0.2, 10, False), ("t", "demodiffusion", 0.2, 11, False)])]
    with pytest.raises(ValueError, match="kinematic outcomes differ"):  # both at the default 8 per re-plan
        compare_pooled(a, b, same_prior=True)
    results = json.loads((a[0] / "results.json").read_text()) | {"config": {"open_loop": 1}}
    (a[0] / "results.json").write_text(json.dumps(results))
    assert open_loop(a[0]) == 1 and open_loop(b[0]) == 8
    with pytest.raises(ValueError, match="different --open-loop, which only --same-prior"):  # two priors share it
        compare_pooled(a, b)
    r = compare_pooled(a, b, same_prior=True)
    assert not r["kinematic_matches"] and r["a_open_loop"] == [1] and r["b_open_loop"] == [8]
    assert r["a_rule_minus_kinematic"]["difference"] == pytest.approx(0.5)  # A rule [T, F] against B's [F, F]
    assert r["a_rule_minus_a_kinematic"]["difference"] == pytest.approx(-0.5)  # against A's own [T, T]
    assert r["a_kinematic_minus_b_kinematic"]["difference"] == pytest.approx(1.0)
    assert r["better_baseline"] == "a_kinematic" and r["a_rule_minus_better_baseline"]["difference"] == pytest.approx(-0.5)
    assert r["a_rule_versus_a_kinematic"]["lost"] == 1 and r["a_rule_versus_a_kinematic"]["rescued"] == 0


def test_identical_compares_two_runs_episode_by_episode(tmp_path: Path) -> None:
    rows = [("t", "kinematic", 0.0, 10, True), ("t", "policy", 1.0, 10, False)]
    a = _run(tmp_path / "a", {"t": 0.2}, rows)
    b = _run(tmp_path / "b", {"t": 0.2}, rows[::-1])  # row order does not matter
    c = _run(tmp_path / "c", {"t": 0.2}, [rows[0], ("t", "policy", 1.0, 10, True)])
    assert identical(a, b)["identical"] and identical(a, b)["episodes"] == 2
    r = identical(a, c)
    assert not r["identical"] and r["differing"] == [["t", "policy", 1.0, 10]]
