"""The report's rules (analysis/rules.py) on synthetic runs: one test per defect that the review of
the v1 REPORT.md found (issue 26), each of which the v1 report would have failed. Defect 2 (flat
across N) is tests/test_reproduce.py::test_flat_scaling_is_decided_between_plateaued_policies_whatever_their_level."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import recorded_traits

from fleetbench.analysis.report import answer, build_tables, claims
from fleetbench.analysis.rules import TIE, best, difference, lagrangian_runs, order, phase_claim, plateau, ranking, reversed_pairs
from fleetbench.analysis.runs import read_runs


def _run(root: Path, algo: str, seed: int, goals, depl=None, *, scenario="navigation-n7", n=7, tag="", cum=None,
         energy=None, length=None, battery=None, cost=None, lam=None, cost_limit=None, train_depl=None):
    """A run directory with one update and one eval row per point of ``goals`` (1,000 steps apart)."""
    k = len(goals)
    depl = depl if depl is not None else [0.0] * k
    train_depl = train_depl if train_depl is not None else depl
    d = root / algo / scenario / (f"seed{seed}-{tag}" if tag else f"seed{seed}")
    d.mkdir(parents=True)
    cfg = {"algo": algo, "scenario": scenario, "seed": seed, "scenario_config": {"num_agents": n}, "algo_config": {},
           "traits": recorded_traits(algo, tag)}
    if cost_limit is not None:
        cfg["algo_config"]["cost_limit"] = cost_limit
    (d / "config.json").write_text(json.dumps(cfg))
    rows, total = [], 0.0
    for i in range(k):
        total = cum[i] if cum is not None else total + train_depl[i] * 10 * n
        rows.append({"kind": "update", "update": i + 1, "env_steps": 1000 * (i + 1), "cum_depletions": total,
                     "episodes": 10, "train_goal_completion": goals[i], "train_depletion_rate": train_depl[i],
                     "train_cost": None if cost is None else cost[i], "lambda": None if lam is None else lam[i]})
        ev = {"kind": "eval", "update": i + 1, "env_steps": 1000 * (i + 1), "goal_completion": goals[i],
              "depletion_rate": depl[i], "mean_battery": 0.7 if battery is None else battery[i],
              "battery_variance": 0.01, "readiness": 1.0, "return": goals[i]}
        if energy is not None:
            ev["energy_used"] = energy[i]
        if length is not None:
            ev["length"] = length[i]
        rows.append(ev)
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (d / "DONE").write_text("{}")
    return d


def _seeds(root, algo, goals_fn, seeds=(0, 1, 2), **kw):
    for s in seeds:
        _run(root, algo, s, goals_fn(s), **{k: (v(s) if callable(v) else v) for k, v in kw.items()})


def _claims(root):
    runs = read_runs(root)
    return {c: (v, e) for c, v, e in claims(runs, build_tables(runs))}, runs


FLAT = lambda level: (lambda s: [level - 0.3, level - 0.1] + [level + 0.005 * (s - 1)] * 8)  # noqa: E731
RISING = lambda top: (lambda s: [top * (k + 1) / 10 + 0.002 * s for k in range(10)])  # noqa: E731


def test_defect1_the_plateau_rule_is_applied_to_every_arm(tmp_path):
    """v1 applied it to the best arm only: SEA-MAPPO (+0.092 over the last 40%) was not named as
    still rising. Now every arm's plateau is stated."""
    _seeds(tmp_path, "mappo", FLAT(0.97))
    _seeds(tmp_path, "sea-mappo", RISING(0.8))
    _seeds(tmp_path, "mappo-lag", FLAT(0.7))
    budget = [ln for ln in answer(read_runs(tmp_path)) if ln.startswith("- **Budget**")][0]
    assert "`mappo` plateaued" in budget and "`mappo-lag` plateaued" in budget
    assert "`sea-mappo` still rising" in budget


def test_defect3_battery_ordering_is_by_energy_per_goal_not_by_the_battery_at_episode_end(tmp_path):
    """v1 compared batteries at the end of episodes lasting 39 (MAPPO) against 98 steps (SEA). The
    ordering is judged by energy per goal reached; the evidence states the episode lengths."""
    ten = lambda x: [x] * 10  # noqa: E731
    # by the battery at the end the claim would hold (0.80 > 0.75 > 0.70); per goal it is reversed
    _seeds(tmp_path, "sea-mappo", lambda s: ten(0.6), energy=lambda s: ten(0.20 + 0.001 * s), battery=ten(0.80),
           length=ten(98))
    _seeds(tmp_path, "ea-mappo", lambda s: ten(0.9), energy=lambda s: ten(0.20 + 0.001 * s), battery=ten(0.75),
           length=ten(60))
    _seeds(tmp_path, "mappo", lambda s: ten(1.0), energy=lambda s: ten(0.19 + 0.001 * s), battery=ten(0.70),
           length=ten(39))
    c, _ = _claims(tmp_path)
    verdict, evidence = c["Final battery ordering SEA-MAPPO > EA-MAPPO > MAPPO (Table 8)"]
    assert verdict == "does not hold", (verdict, evidence)
    assert "energy per goal reached" in evidence and "sea-mappo 98" in evidence and "mappo 39" in evidence


def test_defect4_the_depletion_claim_is_restated_by_phase_and_against_the_mask_alone(tmp_path):
    """v1: "93% fewer depletions holds", true only cumulatively (in the second half MAPPO depleted
    0.005 per robot-episode against SEA's 0.007), and the mask alone already gave 83.9%."""
    early = [0.5, 0.3, 0.1, 0.02, 0.005, 0.005, 0.005, 0.005, 0.005, 0.005]
    sea = [0.02, 0.01, 0.008, 0.007, 0.007, 0.007, 0.007, 0.007, 0.007, 0.007]
    _seeds(tmp_path, "mappo", FLAT(0.97), train_depl=lambda s: [x * (1 + 0.05 * s) for x in early])
    _seeds(tmp_path, "sea-mappo", FLAT(0.9), train_depl=lambda s: [x * (1 + 0.05 * s) for x in sea])
    _seeds(tmp_path, "ea-mappo", FLAT(0.96), tag="mask-only", train_depl=lambda s: [x * 1.5 * (1 + 0.05 * s) for x in sea])
    c, runs = _claims(tmp_path)
    verdict, evidence = c["SEA-MAPPO has 93% fewer cumulative training depletions than MAPPO"]
    assert verdict == "holds cumulatively, not in the last half", (verdict, evidence)
    assert "last half: `sea-mappo` 0.007" in evidence and "vs `mappo` 0.005" in evidence and "(more;" in evidence
    assert "the mask alone (`ea-mappo/mask-only`) gives" in evidence


def test_defect5_a_lowest_value_is_named_only_when_its_interval_excludes_a_tie(tmp_path):
    """v1: "lowest end-of-training depletion: sea-mappo" although its interval overlapped the
    invariant arm's."""
    assert best({"a": [0.010, 0.012, 0.011], "b": [0.011, 0.013, 0.010], "c": [0.2, 0.21, 0.22]},
                lower_is_better=True) == (None, ["a", "b"])
    assert best({"a": [0.010, 0.012, 0.011], "c": [0.2, 0.21, 0.22]}, lower_is_better=True) == ("a", ["a"])
    _seeds(tmp_path, "sea-mappo", FLAT(0.9), depl=lambda s: [0.010 + 0.002 * s] * 10)
    _seeds(tmp_path, "sea-mappo", FLAT(0.9), tag="invariant", depl=lambda s: [0.011 + 0.002 * s] * 10)
    _seeds(tmp_path, "mappo-lag", FLAT(0.9), depl=lambda s: [0.2 + 0.002 * s] * 10)
    end = [ln for ln in answer(read_runs(tmp_path)) if ln.startswith("- **At the end of training**")][0]
    assert TIE in end and "`sea-mappo`, `sea-mappo/invariant`" in end and "apart from every other arm" not in end


def test_defect6_the_lagrangian_curve_says_whether_limits_were_met_lambda_settled_and_limits_separate(tmp_path):
    """v1 drew three cost limits as a curve although their results were indistinguishable, lambda
    grew linearly and never settled, and the measured cost met none of the limits."""
    for lim, tag in ((0.005, "limit0.005"), (0.02, ""), (0.08, "limit0.08")):
        _seeds(tmp_path, "mappo-lag", FLAT(0.75), tag=tag, cost_limit=lim, cost=[1.2] * 10,
               lam=[0.2 * (k + 1) for k in range(10)], cum=lambda s: [300 * (k + 1) + 10 * s for k in range(10)])
    _seeds(tmp_path, "sea-mappo", FLAT(0.7), cum=lambda s: [5 * (k + 1) + s for k in range(10)])
    runs = read_runs(tmp_path)
    lag = lagrangian_runs([r for r in runs if r.algo == "mappo-lag"])
    assert len(lag) == 9 and not any(x["met"] for x in lag) and not any(x["settled"] for x in lag)
    text = "\n".join(answer(runs))
    assert "The limits do not separate the runs" in text and "0 of 9 runs met their limit" in text
    assert "the multiplier settled in 0 of 9" in text and "not a Pareto front" in text
    table = build_tables(runs)["table_lagrangian_runs"]  # every run: its cost against its limit, its lambda
    assert [(r[1], r[3], r[6], r[8]) for r in table.rows] == [(t, f"{lim:g}", "no", "no") for lim, t in (
        (0.005, "limit0.005"), (0.02, "-"), (0.08, "limit0.08")) for _ in range(3)]
    assert all(r[5] == "1.200" and r[7] == "0.200 -> 1.400 -> 2.000" for r in table.rows)


def test_defect7_the_time_driven_contrast_ranks_by_both_metrics_and_says_which_changes(tmp_path):
    """v1: "the answer does not change with the drain" held for depletions, but the completion
    ranking flipped under the time-driven battery (MAPPO-Lag 0.968 > SEA 0.843)."""
    _seeds(tmp_path, "sea-mappo", FLAT(0.95), cum=lambda s: [10 * (k + 1) for k in range(10)])
    _seeds(tmp_path, "mappo-lag", FLAT(0.80), cum=lambda s: [300 * (k + 1) for k in range(10)])
    _seeds(tmp_path, "sea-mappo", FLAT(0.84), tag="timedrain", cum=lambda s: [20 * (k + 1) for k in range(10)])
    _seeds(tmp_path, "mappo-lag", FLAT(0.97), tag="timedrain", cum=lambda s: [400 * (k + 1) for k in range(10)])
    text = "\n".join(answer(read_runs(tmp_path)))
    assert ("The ranking changes with what drives depletion, by goal completion at the end of training; "
            "unchanged, by cumulative training depletions.") in text


def test_a_ranking_changes_only_when_a_decided_pair_reverses(tmp_path):
    """Means that swap inside a tie are no change of ranking: not between metrics, not under the
    time-driven battery, not between families (a winner on one family that ties on the other is
    the same answer); a pair decided both ways is one."""
    from fleetbench.analysis.report import headline

    tied = {"a": [0.90, 0.80, 0.85], "b": [0.86, 0.84, 0.85]}
    swapped = {"a": [0.84, 0.85, 0.86], "b": [0.90, 0.80, 0.88]}
    assert difference(tied["a"], tied["b"]).tie and reversed_pairs(tied, False, swapped, False) == []
    assert order(tied, False) == "`a` ≈ `b`"
    assert "reverses no pair beyond a tie (`b` ≈ `a`)" in ranking({"x": (tied, False), "y": (swapped, False)})
    assert reversed_pairs({"a": [1, 1.1], "b": [0, 0.1]}, False, {"a": [0, 0.1], "b": [1, 1.1]}, False) == [("a", "b")]
    # the time-driven contrast: completion means swap inside a tie
    _seeds(tmp_path, "sea-mappo", FLAT(0.90), cum=lambda s: [10 * (k + 1) for k in range(10)])
    _seeds(tmp_path, "mappo-lag", FLAT(0.89), cum=lambda s: [300 * (k + 1) for k in range(10)])
    _seeds(tmp_path, "sea-mappo", lambda s: FLAT(0.80)(s)[:9] + [0.80 + 0.2 * (s - 1)], tag="timedrain",
           cum=lambda s: [20 * (k + 1) for k in range(10)])
    _seeds(tmp_path, "mappo-lag", lambda s: FLAT(0.82)(s)[:9] + [0.82 - 0.2 * (s - 1)], tag="timedrain",
           cum=lambda s: [400 * (k + 1) for k in range(10)])
    text = "\n".join(answer(read_runs(tmp_path)))
    assert ("The ranking shows no change with what drives depletion (a tie at this number of seeds), by goal "
            "completion at the end of training; unchanged, by cumulative training depletions.") in text, text
    # families: one winner each, different arms, no arm among the best on both
    for fam, (x, y) in {"navigation-n7": (0.95, 0.80), "navigation-scarce-n7": (0.60, 0.75)}.items():
        _seeds(tmp_path / "fam", "mappo", FLAT(x), scenario=fam)
        _seeds(tmp_path / "fam", "ea-mappo", FLAT(y), scenario=fam)
    runs = read_runs(tmp_path / "fam")
    lines = headline({m: [r for r in runs if r.scenario == m] for m in ("navigation-n7", "navigation-scarce-n7")})
    assert ("- Task performance: goal completion at the end of training: changes (no arm among the best on every "
            "family): `navigation-n7` `mappo`; `navigation-scarce-n7` `ea-mappo`.") in lines, lines


def test_defect8_the_fixed_budget_verdict_applies_the_plateau_rule(tmp_path):
    """v1 decided the fixed-budget claim without the convergence test the other verdicts apply."""
    _seeds(tmp_path, "sea-mappo", RISING(0.99))
    _seeds(tmp_path, "mappo", FLAT(0.8))
    c, _ = _claims(tmp_path)
    verdict, _ = c["At a fixed budget SEA-MAPPO reaches 100% goal completion vs 81.5% for MAPPO"]
    assert verdict.startswith("inconclusive (not plateaued: `sea-mappo` still rising"), verdict
    flat = tmp_path / "flat"
    _seeds(flat, "sea-mappo", FLAT(0.97))
    _seeds(flat, "mappo", FLAT(0.8))
    assert _claims(flat)[0]["At a fixed budget SEA-MAPPO reaches 100% goal completion vs 81.5% for MAPPO"][0] == "holds"


def test_rankings_name_their_metric_and_say_when_another_ranks_differently():
    vals = {"goal completion": ({"a": [0.9, 0.91], "b": [0.8, 0.82]}, False),
            "energy per goal reached": ({"a": [0.3, 0.31], "b": [0.2, 0.21]}, True),
            "depletions": ({"a": [1, 2], "b": [5, 6]}, True)}
    text = ranking(vals)
    assert text.startswith(f"Ranked by goal completion (higher is better; ≈: {TIE}): `a` > `b`.")
    assert "Ranked by energy per goal reached instead (lower is better): `b` > `a`." in text and "Depletions ranks them the same." in text


def test_an_order_never_chains_a_tie_that_is_not_one():
    """"a ≈ b ≈ c" reads as three tied arms; when a beats c by an interval that excludes 0 the
    order gives letters instead (a compact letter display): a shared letter is exactly a tie."""
    vals = {"a": [0.90, 0.91, 0.92], "b": [0.78, 0.86, 0.94], "c": [0.80, 0.81, 0.82], "d": [0.50, 0.51, 0.52]}
    assert difference(vals["a"], vals["b"]).tie and difference(vals["b"], vals["c"]).tie
    assert not difference(vals["a"], vals["c"]).tie
    text = order(vals, False)
    assert text == "`a` (a), `b` (ab), `c` (b), `d` (c)", text
    assert ranking({"x": (vals, False)}).startswith(f"Ranked by x (higher is better; a shared letter: {TIE}): `a` (a)")
    assert order(vals, True).startswith("`d` (a), `c` (b), `b` (bc), `a` (c)")
    # transitive ties keep the chain
    assert order({k: vals[k] for k in "acd"}, False) == "`a` > `c` > `d`"
    assert order({"a": [0.90, 0.91, 0.92], "b": [0.89, 0.91, 0.93], "c": [0.5, 0.51, 0.52]}, False) == "`a` ≈ `b` > `c`"


def test_a_change_at_the_tolerance_shows_which_side_of_it_it_is():
    from fleetbench.analysis.rules import Plateau

    assert Plateau("a", 0.80, 0.8204, False).words() == "`a` still rising (0.800 -> 0.820, +0.0204)"
    assert Plateau("a", 0.80, 0.8196, True).words() == "`a` plateaued (0.800 -> 0.820, +0.0196)"
    assert Plateau("a", 0.80, 0.8300, False).words() == "`a` still rising (0.800 -> 0.830, +0.030)"
    assert Plateau("a", 0.80, 0.83, False, 0.0196, 0.04).words() == \
        "`a` still rising (0.800 -> 0.830, +0.030 [+0.0196, +0.0400])"


def test_the_plateau_words_carry_the_interval_of_the_seeds_own_changes(tmp_path):
    """The interval is over the seeds' paired changes: seeds at different levels that all rise by
    the same amount give a narrow interval; seeds that disagree give a wide one. One seed, none."""
    _seeds(tmp_path / "same", "mappo", lambda s: [0.1] * 6 + [0.3 + 0.2 * s] * 2 + [0.33 + 0.2 * s] * 2)
    p = plateau("mappo", read_runs(tmp_path / "same"))
    assert p.plateaued is False and p.lo == pytest.approx(0.03) and p.hi == pytest.approx(0.03)
    assert p.words() == "`mappo` still rising (0.500 -> 0.530, +0.030 [+0.030, +0.030])"
    _seeds(tmp_path / "split", "mappo", lambda s: [0.1] * 6 + [0.5] * 2 + [0.5 + 0.03 * (s - 1) * 3] * 2)
    p = plateau("mappo", read_runs(tmp_path / "split"))  # changes -0.09, 0, +0.09: mean 0, interval wide
    assert p.plateaued is True and p.lo < -0.02 and p.hi > 0.02
    _seeds(tmp_path / "one", "mappo", lambda s: [0.1] * 6 + [0.5, 0.5, 0.53, 0.53], seeds=(0,))
    assert "[" not in plateau("mappo", read_runs(tmp_path / "one")).words()


def test_differences_are_ties_unless_the_interval_excludes_zero():
    assert difference([1.0, 1.1, 0.9], [0.0, 0.1, -0.1]).tie is False
    assert difference([1.0, 1.1, 0.9], [1.05, 0.95, 1.0]).tie is True
    assert difference([1.0], [0.0]).tie is True  # one seed: no interval, no claim
    assert difference([1.0], [0.0]).words() == f"{TIE} (+1.000, no interval from one seed)"  # not [-inf, +inf]
    assert difference([], [0.0]).words() == f"{TIE} (no value on one side)"


def test_phase_claim_and_plateau_on_runs_without_training_episodes(tmp_path):
    """Robust to smoke-sized runs: no finished training episode (NaN phases) is a tie, not a crash."""
    _seeds(tmp_path, "mappo", lambda s: [0.1, 0.2], seeds=(0,), train_depl=[np.nan, np.nan])
    _seeds(tmp_path, "sea-mappo", lambda s: [0.1, 0.2], seeds=(0,), train_depl=[np.nan, np.nan])
    runs = read_runs(tmp_path)
    by = {r.algo: [r] for r in runs}
    pc = phase_claim("sea-mappo", by["sea-mappo"], "mappo", by["mappo"])
    assert all(d.tie for _, _, d in pc["phases"].values())
    assert f"{TIE}; {TIE}" not in pc["words"] and "inf" not in pc["words"]  # said once, no infinite interval
    assert plateau("mappo", by["mappo"]).plateaued is None
    assert answer(runs)  # the whole section renders


@pytest.mark.parametrize("key", ["goal_completion"])
def test_plateau_windows_are_shares_of_the_budget(tmp_path, key):
    _seeds(tmp_path, "mappo", lambda s: [0.1] * 6 + [0.5, 0.5, 0.53, 0.53], seeds=(0,))
    p = plateau("mappo", read_runs(tmp_path))
    assert p.early == pytest.approx(0.5) and p.late == pytest.approx(0.53) and p.plateaued is False


def test_the_end_of_training_verdict_waits_for_every_constraint_arm_to_plateau(tmp_path):
    """A claim about converged policies: with one constraint-handling arm still rising, the
    lowest end-of-training depletion is not named, however far apart the values are."""
    _seeds(tmp_path, "sea-mappo", FLAT(0.9), depl=lambda s: [0.001 * s] * 10)
    _seeds(tmp_path, "mappo-lag", RISING(0.9), depl=lambda s: [0.2 + 0.002 * s] * 10)
    end = [ln for ln in answer(read_runs(tmp_path)) if ln.startswith("- **At the end of training**")][0]
    assert "inconclusive (not plateaued: `mappo-lag` still rising" in end and "apart from every other arm" not in end


def test_the_headline_answers_per_family_and_says_when_the_answer_changes_with_the_constraint(tmp_path):
    """Two families: on the slack one masking and the Lagrangian tie on training depletions, on the
    binding one masking wins; the Lagrangian is still rising on the binding one, so its
    after-convergence cell is inconclusive; the time-driven contrast (tag ``timedrain-invariant``
    names the arm ``sea-mappo/invariant``) flips the completion ranking on the slack family."""
    from fleetbench.analysis.report import headline, write_headline

    cum = lambda per, spread=3: (lambda s: [per * (k + 1) + spread * s for k in range(10)])  # noqa: E731
    _seeds(tmp_path, "mappo", FLAT(0.95), cum=cum(60))
    _seeds(tmp_path, "sea-mappo", FLAT(0.93), tag="invariant", cum=cum(10, 20), depl=lambda s: [0.001 * s] * 10)
    _seeds(tmp_path, "mappo-lag", FLAT(0.90), cum=cum(10.5, 20), depl=lambda s: [0.05 + 0.001 * s] * 10)
    _seeds(tmp_path, "sea-mappo", FLAT(0.80), tag="timedrain-invariant", cum=cum(10))
    _seeds(tmp_path, "mappo-lag", FLAT(0.92), tag="timedrain", cum=cum(30))
    for n in (4, 14):
        _seeds(tmp_path, "sea-mappo", FLAT(0.99 - 0.01 * n), tag="invariant", scenario=f"navigation-n{n}", n=n)
        _seeds(tmp_path, "mappo-lag", FLAT(0.97 - 0.01 * n), scenario=f"navigation-n{n}", n=n, cum=cum(10 * n))
    binding = {"scenario": "navigation-scarce-n7"}
    _seeds(tmp_path, "mappo", FLAT(0.60), cum=cum(400), **binding)
    _seeds(tmp_path, "sea-mappo", FLAT(0.55), tag="invariant", cum=cum(5), **binding)
    _seeds(tmp_path, "mappo-lag", RISING(0.5), cum=cum(300), **binding)
    runs = read_runs(tmp_path)
    scen = {"navigation-n7": ("navigation-n4", "navigation-n7", "navigation-n14"), "navigation-scarce-n7": ("navigation-scarce-n7",)}
    families = {m: [r for r in runs if r.scenario in ss] for m, ss in scen.items()}
    text = "\n".join(headline(families))
    row = lambda start: [ln for ln in text.splitlines() if ln.startswith(start)][0]  # noqa: E731
    train = row("| Handles the constraint best **during training**")
    assert f"{TIE}: `mappo-lag`, `sea-mappo/invariant`" in train or f"{TIE}: `sea-mappo/invariant`, `mappo-lag`" in train
    assert train.rstrip(" |").split(" | ")[-1].startswith("`sea-mappo/invariant` ")
    end = row("| Handles it best **after convergence**")
    assert "`sea-mappo/invariant` 0.001 [" in end and "inconclusive (not plateaued: `mappo-lag`)" in end
    sizes = row("| Across fleet sizes")
    assert "N = 4: fewest depletions `sea-mappo/invariant` 0 [0, 0]; goal completion `sea-mappo/invariant` 0.95 [" in sizes
    assert ("N = 7: fewest depletions tie at this number of seeds: `sea-mappo/invariant`, `mappo-lag`; goal completion "
            "`sea-mappo/invariant` 0.93 [") in sizes, sizes
    # the scaling arms' table and figure: every arm run at several sizes, per N
    from fleetbench.analysis.figures import pyplot, _scaling_arms_figure
    from fleetbench.analysis.rules import scaling_table

    t = scaling_table(families["navigation-n7"])
    assert [r[:3] for r in t.rows] == [[a, str(n), "3"] for a in ("sea-mappo/invariant", "mappo-lag") for n in (4, 7, 14)]
    assert t.rows[5][:2] == ["mappo-lag", "14"] and t.rows[5][3].startswith("0.830 [")
    assert scaling_table(families["navigation-scarce-n7"]) is None  # no arm at several sizes there
    written = _scaling_arms_figure(pyplot(), families["navigation-n7"], tmp_path / "figs-n7")
    assert sorted(Path(w).name for w in written) == ["fig_scaling_arms.pdf", "fig_scaling_arms.png"]
    assert row("| Under the time-driven battery").split(" | ")[1:] == [  # the binding family ran no contrast
        "changes, by goal completion at the end of training; no change shown (a tie), by cumulative training depletions",
        "not run on this family |"]
    assert "`mappo-lag` still rising" in row("| Arms that have not plateaued")
    # masking ties with the Lagrangian on the slack family and wins on the binding one: the same
    # answer at this number of seeds, not a change
    assert ("- Handles the constraint best during training: no change shown (`sea-mappo/invariant` among the best "
            "on every family; each family's best group: `navigation-n7` `mappo-lag`, `sea-mappo/invariant`; "
            "`navigation-scarce-n7` `sea-mappo/invariant`).") in text
    assert "- Task performance: goal completion at the end of training: the same on every family (`mappo`)." in text
    assert "| Goal completion stays flat across N = 4/7/14 |" in text
    out = write_headline(families, tmp_path / "figs", "answer")
    assert "[`navigation-scarce-n7`](navigation-scarce-n7/REPORT.md)" in out.read_text()


def test_every_kind_of_the_taxonomy_is_a_constraint_handling_arm(tmp_path, tmp_path_factory):
    """Masking, action replacement (with or without its penalty) and the Lagrangians answer the
    headline's question; an arm with none of them (MAPPO, EA-MAPPO) does not. Replacement was left
    out once, so the headline's "handles the constraint best" never looked at it."""
    from fleetbench.analysis.report import headline
    from fleetbench.analysis.tables import constraint_arm, group, replacement_arm

    arms = ("sea-mappo", "sea-mappo/invariant", "ea-mappo/mask-only", "mappo-replace", "mappo-replace-penalty",
            "mappo-lag", "mappo-pidlag", "mappo", "ea-mappo")
    kinds = tmp_path_factory.mktemp("kinds")
    for arm in arms:
        algo, _, tag = arm.partition("/")
        _run(kinds, algo, 0, [0.5], tag=tag)
    g = group(read_runs(kinds), "navigation-n7")
    assert all(constraint_arm(g[a]) for a in arms[:7])
    assert not any(constraint_arm(g[a]) for a in ("mappo", "ea-mappo")) and not replacement_arm(g["mappo-lag"])
    cum = lambda per: (lambda s: [per * (k + 1) + s for k in range(10)])  # noqa: E731
    _seeds(tmp_path, "mappo", FLAT(0.9), cum=cum(60))
    _seeds(tmp_path, "mappo-lag", FLAT(0.9), cum=cum(30))
    _seeds(tmp_path, "mappo-replace-penalty", FLAT(0.9), cum=cum(1))
    runs = read_runs(tmp_path)
    text = "\n".join(headline({"navigation-n7": runs}))
    train = [ln for ln in text.splitlines() if ln.startswith("| Handles the constraint best **during training**")][0]
    assert train.endswith("| `mappo-replace-penalty` 11 [10, 12] |"), train  # apart from mappo-lag's 300
    from fleetbench.analysis.report import answer

    assert "## The answer: masking, replacement and Lagrangian constraints" in "\n".join(answer(runs))


def test_no_depletion_on_either_side_is_inconclusive_not_a_failed_claim(tmp_path):
    """0 vs 0 cumulative depletions (a smoke budget) made the 93% claim "does not hold" (a NaN
    reduction fails both comparisons); there is nothing to measure, so it is inconclusive."""
    _seeds(tmp_path, "mappo", FLAT(0.9), cum=lambda s: [0] * 10)
    _seeds(tmp_path, "sea-mappo", FLAT(0.9), cum=lambda s: [0] * 10)
    c, _ = _claims(tmp_path)
    verdict, evidence = c["SEA-MAPPO has 93% fewer cumulative training depletions than MAPPO"]
    assert verdict.startswith("inconclusive") and "0 vs 0" in evidence
