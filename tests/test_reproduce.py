"""Reproduction: analysis golden values, tolerance of partial runs, matrices (pool, Ray, restart),
the Optuna study's resumable storage, bad input."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import recorded_traits

from fleetbench.analysis import regenerate
from fleetbench.analysis.runs import read_runs
from fleetbench.analysis.stats import iqm, stratified_bootstrap_ci
from fleetbench.analysis.tables import table4, table5, table6, table7, table8, table10
from fleetbench.bench.matrix import expand, job_status, run_matrix
from fleetbench.bench.reproduce import profile
from fleetbench.bench.trainer import TIMING_KEYS
from fleetbench.scenarios import ConfigError

TINY = {"num_envs": "2", "rollout_steps": "10", "chunk_length": "5", "hidden": "16", "ppo_epochs": "1",
        "num_minibatches": "2", "train.eval_envs": "2", "train.eval_every": "0.5", "train.eval_min_steps": "0", "train.torch_threads": "1",
        "precision": "fp32"}


def _write_run(root: Path, algo: str, scenario: str, seed: int, n: int, evals: list[dict], cum: int, done=True,
               stopped_early=False, tag: str = ""):
    d = root / algo / scenario / (f"seed{seed}-{tag}" if tag else f"seed{seed}")
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"algo": algo, "scenario": scenario, "seed": seed,
                                               "scenario_config": {"num_agents": n}, "traits": recorded_traits(algo, tag)}))
    rows = []
    for k, e in enumerate(evals, 1):
        steps = 1000 * k
        rows.append({"kind": "update", "update": k, "env_steps": steps, "cum_depletions": cum * k // len(evals),
                     "lambda": 0.5 if "lag" in algo else None, "train_goal_completion": e[0],
                     "train_depletion_rate": e[1]})
        rows.append({"kind": "eval", "update": k, "env_steps": steps, "goal_completion": e[0], "depletion_rate": e[1],
                     "mean_battery": e[2], "battery_variance": 0.01, "readiness": 1.0 - e[1], "return": -10 + 10 * e[0],
                     "fleet_inference_ms_per_step": 0.5 * n})
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if done:
        (d / "DONE").write_text(json.dumps({"stopped_early": stopped_early}))
    return d


@pytest.fixture
def fixture_runs(tmp_path):
    """A small, hand-made set of run logs with known answers."""
    root = tmp_path / "runs"
    # mappo: slow, depletes; sea: fast, safe; two seeds each; 4 evaluations of (goal, depletion, battery)
    _write_run(root, "mappo", "navigation-n7", 0, 7, [(0.2, 0.4, 0.3), (0.5, 0.2, 0.4), (0.8, 0.1, 0.5), (0.96, 0.0, 0.6)], 100)
    _write_run(root, "mappo", "navigation-n7", 1, 7, [(0.1, 0.5, 0.3), (0.4, 0.3, 0.4), (0.7, 0.1, 0.5), (0.85, 0.0, 0.6)], 140)
    _write_run(root, "sea-mappo", "navigation-n7", 0, 7, [(0.6, 0.0, 0.6), (0.96, 0.0, 0.7), (0.97, 0.0, 0.8), (1.0, 0.0, 0.8)], 6)
    _write_run(root, "sea-mappo", "navigation-n7", 1, 7, [(0.5, 0.05, 0.6), (0.91, 0.0, 0.7), (0.99, 0.0, 0.8), (1.0, 0.0, 0.8)], 6)
    _write_run(root, "sea-mappo", "navigation-n4", 0, 4, [(0.7, 0.0, 0.6), (1.0, 0.0, 0.8), (1.0, 0.0, 0.8), (1.0, 0.0, 0.8)], 2)
    return root


def test_analysis_matches_golden_values(fixture_runs):
    runs = read_runs(fixture_runs)
    t4 = table4(runs).data
    assert t4[(0.95, "sea-mappo")] == {"mean": 2500.0, "reached": 2, "of": 2}  # seed 0 at 2000, seed 1 at 3000
    assert t4[(0.95, "mappo")] == {"mean": 4000.0, "reached": 1, "of": 2}
    assert t4[(0.90, "sea-mappo")]["mean"] == 2000.0
    t5 = table5(runs).data
    assert t5["budget"] == 4000 and t5["goal"]["mappo"] == [0.96, 0.85]
    t6 = table6(runs).data
    assert t6["peak"]["mappo"][0] == pytest.approx(0.45) and t6["high"]["mappo"][0] == pytest.approx(2.0)
    # the "training" rows count the training episodes of each update, not the greedy evaluations
    assert t6["high_train"]["mappo"][0] == pytest.approx(2.0) and t6["high_train"]["sea-mappo"][0] == 0.0
    assert t6["goal_std"]["mappo"][0] == pytest.approx(np.mean([np.std([0.2, 0.5, 0.8, 0.96]), np.std([0.1, 0.4, 0.7, 0.85])]))
    t7 = table7(runs).data
    assert t7["cum"]["mappo"][0] == 120 and t7["reduction"]["sea-mappo"] == pytest.approx(0.95)
    t8 = table8(runs).data
    assert t8["mean_battery"]["sea-mappo"] == [pytest.approx(2.3 / 3), pytest.approx(2.3 / 3)]
    assert t8["goal_completion"]["mappo"] == [pytest.approx((0.5 + 0.8 + 0.96) / 3), pytest.approx((0.4 + 0.7 + 0.85) / 3)]
    t10 = table10(runs).data
    assert sorted(t10["goal_completion"]) == [4, 7] and t10["inference"][4][0] == pytest.approx(2.0)


def test_fixed_budget_is_the_budget_not_where_the_first_run_stopped(tmp_path):
    """Table 5 with early stopping: a run that stopped early counts with its last evaluation, a run
    still under way does not count, and the budget is the longest finished run's (issue 16)."""
    from fleetbench.analysis.report import build_tables, claims

    root = tmp_path / "runs"
    _write_run(root, "sea-mappo", "navigation-n7", 0, 7, [(0.96, 0.0, 0.7), (0.97, 0.0, 0.8)], 0, stopped_early=True)
    _write_run(root, "sea-mappo", "navigation-n7", 1, 7, [(0.5, 0.0, 0.6), (0.7, 0.0, 0.6), (0.8, 0.0, 0.7), (0.9, 0.0, 0.7)], 0)
    _write_run(root, "mappo", "navigation-n7", 0, 7, [(0.3, 0.2, 0.4), (0.5, 0.1, 0.4), (0.6, 0.1, 0.5), (0.7, 0.1, 0.5)], 40)
    _write_run(root, "mappo", "navigation-n7", 1, 7, [(0.2, 0.2, 0.4), (0.4, 0.1, 0.4)], 20, done=False)  # under way
    runs = read_runs(root)
    t5 = table5(runs).data
    assert t5["budget"] == 4000  # not 2000, where the early-stopped run ended
    assert t5["goal"]["sea-mappo"] == [0.97, 0.9]
    assert t5["goal"]["mappo"][0] == 0.7 and np.isnan(t5["goal"]["mappo"][1])
    # neither method reached 95% on every seed in the same way: MAPPO never did, SEA-MAPPO did -> not "does not hold"
    verdicts = {c: v for c, v, _ in claims(runs, build_tables(runs))}
    assert verdicts["SEA-MAPPO reaches 95% goal completion 19x faster than MAPPO"] == "holds qualitatively"
    slow = tmp_path / "slow"
    _write_run(slow, "sea-mappo", "navigation-n7", 0, 7, [(0.5, 0.0, 0.7), (0.9, 0.0, 0.8)], 0)
    _write_run(slow, "mappo", "navigation-n7", 0, 7, [(0.3, 0.2, 0.4), (0.6, 0.1, 0.4)], 10)
    runs = read_runs(slow)
    verdicts = {c: v for c, v, _ in claims(runs, build_tables(runs))}
    assert verdicts["SEA-MAPPO reaches 95% goal completion 19x faster than MAPPO"].startswith("inconclusive")


def test_flat_scaling_is_decided_between_plateaued_policies_whatever_their_level(tmp_path):
    """Defect 2 of issue 26: N = 4 and 14 had plateaued 15.5 points apart and the report said
    "inconclusive (not converged)" because they were below 90%. Now: policies that have plateaued
    are compared whatever their level; a difference needs intervals that exclude a tie; a size
    still learning makes the verdict inconclusive unless two plateaued sizes are already apart."""
    from fleetbench.analysis.report import build_tables, claims

    def verdict(goals: dict[int, list[float]], name: str, rising: tuple = ()) -> str:
        root = tmp_path / name
        for n, gs in goals.items():
            for seed, g in enumerate(gs):
                curve = [(g * k / 10, 0.0, 0.7) for k in range(1, 11)] if n in rising else [(g, 0.0, 0.7)] * 5
                _write_run(root, "sea-mappo", f"navigation-n{n}", seed, n, curve, 0)
        runs = read_runs(root)
        return {c: v for c, v, _ in claims(runs, build_tables(runs))}["Goal completion stays flat across N = 4/7/14"]

    three = lambda m: [m - 0.01, m, m + 0.01]  # noqa: E731
    assert verdict({4: three(0.62), 7: three(0.72), 14: three(0.78)}, "plateaued-apart") == "does not hold"
    assert verdict({4: three(0.62), 7: three(0.72), 14: three(0.78)}, "n7-rising", rising=(7,)) == "does not hold"
    assert verdict({4: three(0.95), 7: three(0.96), 14: three(0.96)}, "n7-rising-flat",
                   rising=(7,)).startswith("inconclusive (not plateaued: `sea-mappo N = 7` still rising")
    assert verdict({4: [0.62], 7: [0.72], 14: [0.78]}, "one-seed") == "inconclusive (tie at this number of seeds)"
    assert verdict({4: three(0.97), 7: three(0.95), 14: three(0.96)}, "converged-flat") == "holds"


def test_regenerate_writes_every_table_figure_and_report(fixture_runs, tmp_path):
    out = tmp_path / "figs"
    regenerate(fixture_runs, out)
    names = {p.name for p in out.iterdir()}
    for t in ("table4_sample_efficiency", "table5_fixed_budget", "table6_stability", "table7_cumulative",
              "table8_converged", "table10_scaling", "table_masking_vs_lagrangian"):
        assert f"{t}.md" in names and f"{t}.csv" in names
    for f in ("fig2_goal_completion", "fig3_depletion_rate", "fig4_mean_battery", "fig5_battery_variance",
              "fig6_readiness", "fig7_returns", "fig9_returns_by_fleet_size", "fig10_mean_battery_by_fleet_size",
              "fig_masking_vs_lagrangian", "fig_training_violations", "fig_pareto"):
        assert f"{f}.png" in names and f"{f}.pdf" in names
    assert {p.stem for p in out.glob("*.png")} == {p.stem for p in out.glob("*.pdf")}  # a PDF for every PNG
    report = (out / "REPORT.md").read_text()
    assert "Headline claims" in report and "9.36 M" in report and "holds" in report
    again = tmp_path / "figs2"
    regenerate(fixture_runs, again)
    # byte for byte: tables (fixed random state), figures (no timestamps in PNG/PDF metadata), REPORT.md
    assert sorted(p.name for p in again.iterdir()) == sorted(names)
    for name in names:
        assert (out / name).read_bytes() == (again / name).read_bytes(), name


def test_variants_are_arms_side_studies_are_not_and_pairs_get_a_probability_of_improvement(fixture_runs):
    from fleetbench.analysis.stats import probability_of_improvement
    from fleetbench.analysis.tables import group, table_probability_of_improvement

    assert probability_of_improvement([1, 2, 3], [1, 2, 3])[0] == 0.5
    assert probability_of_improvement([5, 6], [1, 2])[0] == 1.0
    assert probability_of_improvement([5, 6], [1, 2], higher_is_better=False)[0] == 0.0
    _write_run(fixture_runs, "sea-mappo", "navigation-n7", 2, 7, [(0.9, 0.0, 0.7)] * 4, 3)  # untagged third seed
    inv = _write_run(fixture_runs, "sea-mappo", "navigation-n7", 5, 7, [(0.99, 0.0, 0.8)] * 4, 1)
    inv.rename(inv.with_name("seed0-invariant"))
    side = _write_run(fixture_runs, "mappo-lag", "navigation-n7", 0, 7, [(0.5, 0.1, 0.5)] * 4, 50)
    side.rename(side.with_name("seed0-limit0.005"))
    runs = read_runs(fixture_runs)
    g = group(runs, "navigation-n7")
    assert set(g) == {"mappo", "sea-mappo", "sea-mappo/invariant"}  # the sweep is not an arm
    poi = table_probability_of_improvement(runs).data
    assert poi[("sea-mappo", "sea-mappo/invariant")]["goal_completion"][0] == 0.0  # 0.99 beats every seed
    p, lo, hi = poi[("mappo", "sea-mappo")]["fewer_depletions"]
    assert p == 0.0 and lo <= p <= hi


def test_the_standard_layout_answers_every_question_of_the_report(tmp_path):
    """Every side of the standard profile at once (arms, the invariant scaling arm at N = 4/7/14, the
    cost-limit sweep, the time-driven contrast): REPORT.md's answer covers fleet sizes and the
    contrast, says whether the ranking changes, and the sweep stays out of the arms."""
    from fleetbench.analysis.report import answer
    from fleetbench.analysis.tables import group, table10

    root = tmp_path / "runs"

    def run(algo, scen, seed, n, goal, cum, tag=""):
        _write_run(root, algo, scen, seed, n, [(goal * k / 4, 0.01, 0.7) for k in range(1, 5)], cum, tag=tag)

    for s in (0, 1):
        run("mappo", "navigation-n7", s, 7, 0.99, 2000 + s)
        run("sea-mappo", "navigation-n7", s, 7, 0.7, 200 + s)
        run("mappo-lag", "navigation-n7", s, 7, 0.8, 3500 + s)
        for n, goal in ((4, 0.9), (7, 0.72), (14, 0.6)):
            run("sea-mappo", f"navigation-n{n}", s, n, goal, 50 * n + s, "invariant")
        for lim, cum in (("0.005", 1500), ("0.08", 5000)):
            run("mappo-lag", "navigation-n7", s, 7, 0.75, cum + s, f"limit{lim}")
        run("sea-mappo", "navigation-n7", s, 7, 0.95, 900 + s, "timedrain")  # time-driven: the ranking flips
        run("mappo-lag", "navigation-n7", s, 7, 0.9, 100 + s, "timedrain")
    runs = read_runs(root)
    assert set(group(runs, "navigation-n7")) == {"mappo", "sea-mappo", "sea-mappo/invariant", "mappo-lag"}
    text = "\n".join(answer(runs))
    assert "**Across fleet sizes** (`sea-mappo/invariant`): N = 4" in text and "N = 14" in text
    assert "**The Lagrangian side as a curve** (`mappo-lag`" in text and "limit 0.005 (2 seeds)" in text
    assert "limit 0.08 (2 seeds)" in text and "limit 0.005 (2 seeds): cumulative training depletions 1,500" in text
    assert "the curve pays 1,500 depletions per run, more than every masking arm (the most, `sea-mappo/invariant`, pays 350)" in text
    assert "**Under the time-driven battery**" in text
    assert "Ranked by cumulative training depletions (≈: tie at this number of seeds): `mappo-lag` > `sea-mappo` under the time-driven battery" in text
    assert "The ranking changes with what drives depletion, by cumulative training depletions and by goal completion" in text
    assert [row[0] for row in table10(runs).rows][:1] and table10(runs).data  # the scaling table is filled
    out = regenerate(root, tmp_path / "figs", deploy=None)
    assert out["stale"] == [] and (tmp_path / "figs" / "fig_pareto.pdf").is_file()


def test_partial_and_killed_runs_are_tolerated(fixture_runs):
    d = _write_run(fixture_runs, "ea-mappo", "navigation-n7", 0, 7, [(0.1, 0.3, 0.3), (0.3, 0.2, 0.4)], 50, done=False)
    with open(d / "metrics.jsonl", "a") as f:
        f.write('{"kind": "eval", "update": 3, "env_st')  # torn by a kill
    runs = read_runs(fixture_runs)
    ea = [r for r in runs if r.algo == "ea-mappo"][0]
    assert len(ea.evals) == 2 and not ea.done
    table8(runs)  # still computes with the unfinished run


def test_analysis_never_drops_a_run_silently(fixture_runs, tmp_path):
    """Runs with a missing metrics.jsonl, a missing or broken config.json, or a corrupt middle line
    are named on stderr and in REPORT.md's provenance; --strict refuses with exit 2."""
    bad = {
        "no-metrics": _write_run(fixture_runs, "mappo", "navigation-n4", 5, 4, [(0.1, 0.1, 0.1)], 1),
        "no-config": _write_run(fixture_runs, "mappo", "navigation-n4", 6, 4, [(0.1, 0.1, 0.1)], 1),
        "bad-config": _write_run(fixture_runs, "mappo", "navigation-n4", 7, 4, [(0.1, 0.1, 0.1)], 1),
        "corrupt": _write_run(fixture_runs, "mappo", "navigation-n4", 8, 4, [(0.1, 0.1, 0.1)] * 3, 1),
    }
    (bad["no-metrics"] / "metrics.jsonl").unlink()
    (bad["no-config"] / "config.json").unlink()
    (bad["bad-config"] / "config.json").write_text("{not json")
    lines = (bad["corrupt"] / "metrics.jsonl").read_text().splitlines()
    lines[1] = "garbage"
    (bad["corrupt"] / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    cwd = Path(__file__).parents[1]
    out = tmp_path / "figs"
    p = subprocess.run([sys.executable, "-m", "fleetbench", "figures", "--runs", str(fixture_runs), "--out", str(out),
                        "--deploy", ""], capture_output=True, text=True, cwd=cwd)
    assert p.returncode == 0, p.stderr
    warned = [ln for ln in p.stderr.splitlines() if ln.startswith("analysis: skipped")]
    assert len(warned) == 4
    for d in bad.values():
        assert any(str(d) in ln for ln in warned)
    report = (out / "REPORT.md").read_text()
    assert "## Provenance" in report and "Left out (4" in report
    for why in ("no metrics.jsonl", "no config.json", "not valid JSON", "line 2 is not valid JSON"):
        assert why in report, why
    assert json.loads(p.stdout)["skipped"] == 4 and json.loads(p.stdout)["runs"] == 5
    p = subprocess.run([sys.executable, "-m", "fleetbench", "figures", "--runs", str(fixture_runs), "--out",
                        str(tmp_path / "strict"), "--strict"], capture_output=True, text=True, cwd=cwd)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "--strict" in p.stderr


def test_iqm_and_bootstrap():
    assert iqm([1, 2, 3, 4, 100, 5, 6, 7]) == pytest.approx(4.5)
    p, lo, hi = stratified_bootstrap_ci([np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.5, 0.6])])
    assert lo <= p <= hi
    assert stratified_bootstrap_ci([np.array([0.1, 0.2, 0.3, 0.4])]) == stratified_bootstrap_ci([np.array([0.1, 0.2, 0.3, 0.4])])


def _metric_rows(run_dir: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING_KEYS} for line in open(run_dir / "metrics.jsonl")]


def test_ray_backend_matches_the_process_pool(tmp_path):
    pytest.importorskip("ray")
    jobs = expand(["mappo", "sea-mappo"], ["navigation-n4"], [0], 20, TINY)
    run_matrix(jobs, tmp_path / "pool", backend="process", workers=2, echo=lambda s: None)
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        run_matrix(jobs, tmp_path / "ray", backend="ray", echo=lambda s: None)
    finally:
        ray.shutdown()
    for j in jobs:
        assert _metric_rows(j.run_dir(tmp_path / "pool")) == _metric_rows(j.run_dir(tmp_path / "ray"))


def test_matrix_killed_half_way_restarts_without_redoing_finished_runs(tmp_path):
    root = tmp_path / "m"
    jobs = expand(["mappo", "ea-mappo", "sea-mappo"], ["navigation-n4"], [0], 60, TINY)
    code = ("import sys; from fleetbench.bench.matrix import expand, run_matrix; "
            f"jobs = expand(['mappo', 'ea-mappo', 'sea-mappo'], ['navigation-n4'], [0], 60, {TINY!r}); "
            f"run_matrix(jobs, {str(root)!r}, workers=1, echo=print)")
    p = subprocess.Popen([sys.executable, "-c", code], cwd=Path(__file__).parents[1], start_new_session=True)

    deadline = time.time() + 300  # generous: the machine may be busy
    while not any(j.run_dir(root).joinpath("DONE").exists() for j in jobs) and time.time() < deadline:
        time.sleep(0.2)
    os.killpg(p.pid, 9)  # the driver and its pool workers: a hard kill mid-matrix
    p.wait()
    time.sleep(0.5)
    finished = [j for j in jobs if j.run_dir(root).joinpath("DONE").exists()]
    assert finished and len(finished) < 3
    before = {str(j.run_dir(root)): (j.run_dir(root) / "metrics.jsonl").read_bytes() for j in finished}
    records = run_matrix(jobs, root, workers=1, echo=lambda s: None)
    skipped = [r for r in records if r["status"] == "skipped (done)"]
    assert len(skipped) == len(finished)
    for path, data in before.items():
        assert (Path(path) / "metrics.jsonl").read_bytes() == data  # not redone
    assert all(job_status(j, root) == "done" for j in jobs)


def test_optuna_study_resumes_from_its_storage(tmp_path):
    from fleetbench.bench.studies import run_safety_study

    d = tmp_path / "study"
    r1 = run_safety_study(d, "navigation-n4", 1, 20, TINY, seed=0, echo=lambda s: None)
    assert r1["trials"] == 1
    figs = tmp_path / "figs"
    r2 = run_safety_study(d, "navigation-n4", 2, 20, TINY, seed=0, out_dir=figs, echo=lambda s: None)
    assert r2["trials"] == 2 and len(list(d.glob("trial_*"))) == 2  # one new trial, the first kept
    assert sorted(Path(p).name for p in r2["figures"]) == ["figA3_sensitivity.pdf", "figA3_sensitivity.png"]
    out = regenerate(d, figs, deploy=None, extra=r2["figures"])  # as `reproduce` does: A.3 is listed, not stale
    assert out["stale"] == [] and "`figA3_sensitivity.png`" in (figs / "REPORT.md").read_text()
    with pytest.raises(ConfigError, match="another objective"):
        run_safety_study(d, "navigation-n4", 2, 40, TINY, seed=0, echo=lambda s: None)


def _study_code(d: Path, n: int) -> str:
    return ("from fleetbench.bench.studies import run_safety_study; "
            f"run_safety_study({str(d)!r}, 'navigation-n4', {n}, 60, {TINY!r}, seed=0, echo=lambda s: None)")


def _completed(d: Path) -> list[tuple]:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    study = optuna.load_study(study_name="sea-mappo-safety",
                              storage=JournalStorage(JournalFileBackend(str(d / "sea_safety.journal"))))
    done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    return [(t.user_attrs["slot"], t.params, t.value) for t in sorted(done, key=lambda t: t.user_attrs["slot"])]


def test_optuna_study_killed_mid_trial_resumes_as_if_uninterrupted(tmp_path):
    """A trial killed mid-run (here: during its final checkpoint write) is re-run with the same
    parameters in the same slot, and the sampler proposes what it would have without the kill."""
    from fleetbench.bench.studies import run_safety_study

    cwd = Path(__file__).parents[1]
    a, b = tmp_path / "interrupted", tmp_path / "straight"
    subprocess.run([sys.executable, "-c", _study_code(a, 1)], cwd=cwd, check=True)
    p = subprocess.run([sys.executable, "-c", _study_code(a, 2)], cwd=cwd,
                       env={**os.environ, "FLEETBENCH_CRASH_DURING_CHECKPOINT": "3"})
    assert p.returncode == 17  # died inside trial 1
    assert len(_completed(a)) == 1
    run_safety_study(a, "navigation-n4", 3, 60, TINY, seed=0, echo=lambda s: None)
    run_safety_study(b, "navigation-n4", 3, 60, TINY, seed=0, echo=lambda s: None)
    assert _completed(a) == _completed(b)
    assert len({str(t[1]) for t in _completed(a)}) == 3  # three different proposals, not trial 0 again
    assert sorted(p.name for p in a.glob("trial_*")) == ["trial_000", "trial_001", "trial_002"]


def test_pool_workers_die_with_the_matrix_process(tmp_path):
    """kill -9 of the matrix process alone: its spawn workers exit too (they do not go on training
    queued jobs or idle forever), and the run they were training resumes on the next matrix run."""
    root = tmp_path / "m"
    code = ("from fleetbench.bench.matrix import expand, run_matrix; "
            f"jobs = expand(['mappo', 'ea-mappo'], ['navigation-n4'], [0], 20000, {TINY!r}); "
            f"run_matrix(jobs, {str(root)!r}, workers=2, echo=print)")
    p = subprocess.Popen([sys.executable, "-c", code], cwd=Path(__file__).parents[1], start_new_session=True)
    try:
        deadline = time.time() + 300  # generous: the machine may be busy
        while time.time() < deadline and len(list(root.rglob("metrics.jsonl"))) < 2:
            time.sleep(0.2)
        kids = _children(p.pid)
        assert len(kids) >= 2
        os.kill(p.pid, 9)
        p.wait()
        deadline = time.time() + 15
        while time.time() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.2)
        assert not [k for k in kids if _alive(k)]
    finally:
        try:
            os.killpg(p.pid, 9)
        except ProcessLookupError:
            pass


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_the_plateau_rule_says_whether_the_budget_was_long_enough(tmp_path):
    from fleetbench.analysis.rules import plateau

    _write_run(tmp_path, "mappo", "navigation-n7", 0, 7, [(0.5, 0, 0.5)] * 5 + [(0.90, 0, 0.5), (0.90, 0, 0.5), (0.91, 0, 0.5),
                                                          (0.90, 0, 0.5), (0.91, 0, 0.5)], 0)
    _write_run(tmp_path, "ea-mappo", "navigation-n7", 0, 7, [(0.1 * k, 0, 0.5) for k in range(10)], 0)
    runs = {r.algo: r for r in read_runs(tmp_path)}
    assert plateau("mappo", [runs["mappo"]]).plateaued is True
    assert plateau("ea-mappo", [runs["ea-mappo"]]).words().startswith("`ea-mappo` still rising")


def test_the_standard_profile_is_the_issue_16_matrix_and_profiles_keep_to_their_folders():
    from pathlib import Path as P

    from fleetbench.bench.reproduce import default_dirs, jobs_for

    p = profile("standard")
    jobs = jobs_for(p)
    main = [j for j in jobs if j.scenario == "navigation-n7" and j.tag in ("", "invariant", "mask-only")]
    arms = {(j.algo, j.tag) for j in main}
    assert arms == {("mappo", ""), ("ea-mappo", ""), ("sea-mappo", ""), ("sea-mappo", "invariant"),
                    ("ea-mappo", "mask-only"), ("mappo-lag", ""), ("mappo-pidlag", "")}
    assert len(main) == 7 * 5 and min(j.steps for j in jobs) >= 200_000
    assert [j.seed for j in main[:7]] == [0] * 7  # seed-major: every arm's seed 0 first
    scaling = [j for j in jobs if j.scenario != "navigation-n7"]
    assert {(j.scenario, j.seed) for j in scaling} == {(s, k) for s in ("navigation-n4", "navigation-n14") for k in range(5)}
    sweep = {j.tag for j in jobs if j.tag.startswith("limit")}
    assert len(sweep) == 2 and {j.algo for j in jobs if j.tag.startswith("limit")} == {"mappo-lag"}  # + the default
    drain = [j for j in jobs if j.tag == "timedrain"]
    assert {j.algo for j in drain} == {"sea-mappo", "mappo-lag"} and len(drain) == 6
    assert ("env.battery_drain", "total") in drain[0].overrides
    mask_only = next(j for j in main if j.tag == "mask-only").spec()
    assert mask_only.algo_cfg.use_mask and mask_only.env_overrides["mask"] == "paper" and mask_only.algo_cfg.w_safety == 0
    # the committed answer and the main job's outputs never share a folder
    assert default_dirs(p) == (P("results/standard"), P("paper_figures"))
    assert default_dirs(profile("quick")) == (P("runs/quick"), P("runs/quick/figures"))
    assert default_dirs(profile("smoke"))[1] != P("paper_figures")


def _tuned(root, algo, winner, overrides):
    (root / algo).mkdir(parents=True, exist_ok=True)
    (root / algo / "tuning.json").write_text(json.dumps({"overrides": overrides, "confirmation": {
        "winner": "trial_001", "winner_params": winner}}))


def test_the_answer_profile_runs_every_arm_tuned_on_both_constraints(tmp_path):
    """Issue 26's matrix: nine arms x 5 seeds on the slack and the binding scenario, each tuned arm
    with its study's confirmed winner (the mask-only arm and the invariant SEA arm with their
    algorithm's), the scaling arms at N = 4 and 14 of both families, Lagrangian cost-limit sweeps on
    the binding scenario and the time-driven contrast; an untuned or differently tuned study is an error."""
    import dataclasses

    from fleetbench.bench.reproduce import jobs_for, tuned_settings

    shared = {"hidden": "128", "ppo_epochs": "5", "train.eval_every": "0.05", "train.torch_threads": "1"}
    winners = {"ea-mappo": {"w_energy": 0.4, "w_balance": 0.2}, "sea-mappo": {"w_safety": 0.3, "env.b_mask": 0.2},
               "mappo-lag": {"lambda_lr": 0.01, "lambda_init": 0.5},
               "mappo-pidlag": {"pid_kp": 0.1, "pid_ki": 0.01, "pid_kd": 0.01, "lambda_init": 0.0},
               "mappo-replace-penalty": {"w_intervene": 0.7}}
    for algo, w in winners.items():
        _tuned(tmp_path, algo, w, shared)
    p = dataclasses.replace(profile("answer"), tuned_from=str(tmp_path))
    from fleetbench.bench.reproduce import plan

    left = plan(p, str(tmp_path / "runs"))  # `reproduce --plan`: nothing trained yet, so nothing picked
    assert (left["jobs"], left["new"], left["waiting"], left["done"]) == (154, 108, 46, 0)
    assert left["picks"] == {"masking": None, "lagrangian": None} and not (tmp_path / "runs").exists()
    assert len(jobs_for(p, tmp_path / "runs")) == 108 and not any(j.scenario.endswith(("n4", "n14")) for j in jobs_for(p))
    (tmp_path / "runs").mkdir()  # as the main runs would pick them (test_picks_...)
    (tmp_path / "runs" / "picks.json").write_text(json.dumps({"masking": {"arm": "sea-mappo/invariant"},
                                                              "lagrangian": {"arm": "mappo-lag"}}))
    jobs = jobs_for(p, tmp_path / "runs")
    fams = {"navigation-n7": ("navigation-n4", "navigation-n14"),
            "navigation-scarce-n7": ("navigation-scarce-n4", "navigation-scarce-n14")}
    arms = {("mappo", ""), ("ea-mappo", ""), ("sea-mappo", ""), ("sea-mappo", "invariant"), ("ea-mappo", "mask-only"),
            ("mappo-lag", ""), ("mappo-pidlag", ""), ("mappo-replace", ""), ("mappo-replace-penalty", "")}
    for main, sizes in fams.items():
        on = [j for j in jobs if j.scenario == main and not j.tag.startswith(("limit", "timedrain"))]
        assert {(j.algo, j.tag) for j in on} == arms and len(on) == 9 * 5
        assert {(j.algo, j.tag, j.scenario, j.seed) for j in jobs if j.scenario in sizes} == {
            (a, t, s, k) for a, t in (("sea-mappo", "invariant"), ("mappo-lag", "")) for s in sizes for k in range(5)}
        drain = [j for j in jobs if j.scenario == main and j.tag.startswith("timedrain")]
        if main == "navigation-scarce-n7":  # no strategy keeps the constraint there under that battery
            assert drain == []
            continue
        assert {(j.algo, j.tag) for j in drain} == {("sea-mappo", "timedrain-invariant"), ("mappo-lag", "timedrain")}
        assert len(drain) == 6 and all(("env.battery_drain", "total") in j.overrides for j in drain)
    sweep = [j for j in jobs if j.tag.startswith("limit")]
    assert {(j.algo, j.scenario, j.tag) for j in sweep} == {
        (a, "navigation-scarce-n7", f"limit{lim}") for a in ("mappo-lag", "mappo-pidlag") for lim in ("0.2", "0.3", "0.4")}
    assert len(sweep) == 18 and len(jobs) == 90 + 40 + 18 + 6 == len(set(jobs))
    # the main runs first (the picks read them), then every other run by seed, so that a matrix
    # stopped part of the way has every question's runs at its first seeds (the contrast's 3
    # before the scaling arms' seeds 3-4)
    assert all(j.scenario in fams and not j.tag.startswith(("limit", "timedrain")) for j in jobs[:90])
    rest = [j.seed for j in jobs[90:]]
    assert rest == sorted(rest) and rest[0] == 0
    assert max(k for k, j in enumerate(jobs) if j.tag.startswith("timedrain")) < min(
        k for k, j in enumerate(jobs) if j.seed == 3 and j.scenario.endswith(("n4", "n14")))
    for j in jobs:  # every run of a tuned algorithm carries its winner; the others none of it
        ov = dict(j.overrides)
        assert all(ov[k] == str(v) for k, v in winners.get(j.algo, {}).items()), (j.algo, j.tag)
        assert ov["hidden"] == "128" and ov["ppo_epochs"] == "5" and ov["precision"] == "fp32"
    inv = next(j for j in jobs if j.tag == "invariant").spec()
    assert inv.env_overrides == {"mask": "invariant", "b_mask": 0.2} and inv.algo_cfg.w_safety == 0.3
    assert next(j for j in jobs if j.algo == "mappo").spec().algo_cfg.w_energy == 0  # untouched
    left = plan(p, str(tmp_path / "runs"))
    assert (left["jobs"], left["new"], left["waiting"], left["done"]) == (154, 154, 0, 0)
    # the precision is pinned (fp32, which every study here was tuned in): a study whose runs were
    # trained in another precision is refused, whatever `auto` gives on this machine
    trial = tmp_path / "mappo-lag" / "trial_000"
    trial.mkdir()
    (trial / "config.json").write_text(json.dumps({"algo_config": {"precision": "fp32"}}))
    # beside its winner, the rule its committed runs were trained with (the arm's default is another now)
    pinned = {"lambda_rule": "adam", "cost_gamma": "0.99", "cost_scale": "none"}
    assert tuned_settings(p)["mappo-lag"] == {**pinned, **{k: str(v) for k, v in winners["mappo-lag"].items()}}
    (trial / "config.json").write_text(json.dumps({"algo_config": {"precision": "bf16"}}))
    with pytest.raises(ConfigError, match=r"^tuned_from: .*mappo-lag/tuning.json was tuned in precision bf16, "
                                          r"the profile runs fp32"):
        tuned_settings(p)
    # a study of other shared settings, or one without a confirmation, is refused in one line
    _tuned(tmp_path, "mappo-lag", winners["mappo-lag"], {**shared, "hidden": "256"})
    with pytest.raises(ConfigError, match=r"^tuned_from: .*mappo-lag/tuning.json was tuned with settings"):
        tuned_settings(p)
    (tmp_path / "mappo-lag" / "tuning.json").write_text(json.dumps({"overrides": shared, "best_params": {}}))
    with pytest.raises(ConfigError, match=r"^tuned_from: .*holds no confirmed tuning of mappo-lag"):
        jobs_for(p)


def _finish(job, root: Path, objective: float):
    """A finished run of ``job`` (the config its spec writes) whose last three greedy evaluations
    score ``objective`` on the tuning objective (goal completion = battery = objective / 0.8)."""
    from fleetbench.bench.identity import versions
    from fleetbench.common.rundir import RunDir

    spec, rd = job.spec(), RunDir(job.run_dir(root))
    rd.path.mkdir(parents=True)
    rd.start(dict(spec.to_json(), config_hash=spec.config_hash(), versions=versions(spec.scenario)))
    x = objective / 0.8
    rows = [{"kind": "eval", "update": k, "env_steps": 10 * k, "goal_completion": x, "mean_battery": x,
             "depletion_rate": 0.0} for k in (1, 2, 3)]
    (rd.path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    rd.mark_done({"env_steps": job.steps, "update": 3, "stopped_early": False})


def test_picks_fill_the_scaling_and_contrast_arms_from_the_finished_main_runs_once(tmp_path):
    """The answer's scaling and contrast arms are "the best masking arm" and "the best Lagrangian
    arm": a role waits until every main run of its candidates (every seed, every family) has
    finished, then the best mean tuning objective wins, and the pick is kept (picks.json), so a
    later run does not move it; a candidate that is not a main arm is a one-line error."""
    import dataclasses

    from fleetbench.bench.reproduce import Profile, jobs_for, picks, plan, waiting

    p = Profile("t", "navigation-n4", (0, 1), 40, TINY, ("navigation-n7",),
                arms=(("mappo", "", {}), ("ea-mappo", "", {}), ("sea-mappo", "inv", {"env.mask": "invariant"})),
                picks=(("best", ("ea-mappo", "sea-mappo/inv")),), scaling_arm=("@best", "", {}), scaling_seeds=1,
                contrast=(("@best", "mappo"), (0,)), more_families=(("navigation-scarce-n4", ("navigation-scarce-n7",)),))
    root = tmp_path / "runs"
    main = jobs_for(p, root)
    assert len(main) == 3 * 2 * 2 + 2 and waiting(p, picks(p, root)) == 2 + 2  # mappo's contrast does not wait
    score = {("ea-mappo", 0): 0.70, ("ea-mappo", 1): 0.50, ("sea-mappo", 0): 0.62, ("sea-mappo", 1): 0.62}
    for j in main:
        if not j.tag.startswith("timedrain") and not (j.algo == "sea-mappo" and j.seed == 1 and "scarce" in j.scenario):
            _finish(j, root, score.get((j.algo, j.seed), 0.3))
    assert picks(p, root, record=True) == {"best": None} and not (root / "picks.json").exists()  # one still to run
    last = next(j for j in main if j.algo == "sea-mappo" and j.seed == 1 and "scarce" in j.scenario)
    _finish(last, root, 0.62)
    assert plan(p, str(root))["picks"] == {"best": "sea-mappo/inv"} and not (root / "picks.json").exists()
    jobs = jobs_for(p, root, record=True)  # 0.62 on average against ea-mappo's 0.60, though it won seed 0
    kept = json.loads((root / "picks.json").read_text())
    assert kept["best"]["arm"] == "sea-mappo/inv" and kept["best"]["scores"]["ea-mappo"] == pytest.approx(0.6)
    added = [j for j in jobs if j not in main]
    assert {(j.algo, j.tag, j.scenario, j.seed) for j in added} == {
        ("sea-mappo", "inv", "navigation-n7", 0), ("sea-mappo", "inv", "navigation-scarce-n7", 0),
        ("sea-mappo", "timedrain-inv", "navigation-n4", 0), ("sea-mappo", "timedrain-inv", "navigation-scarce-n4", 0)}
    assert all(("env.mask", "invariant") in j.overrides for j in added)
    assert waiting(p, picks(p, root)) == 0 and plan(p, str(root))["jobs"] == len(jobs) == len(main) + 4
    (root / "ea-mappo" / "navigation-n4" / "seed1" / "metrics.jsonl").write_text(json.dumps(
        {"kind": "eval", "goal_completion": 1.0, "mean_battery": 1.0, "depletion_rate": 0.0}) + "\n")
    assert picks(p, root) == {"best": "sea-mappo/inv"}  # kept, whatever a run says later
    with pytest.raises(ConfigError, match=r"^picks\.best: 'mappo-lag' is not a main arm of profile t"):
        picks(dataclasses.replace(p, picks=(("best", ("mappo-lag",)),)), root)
    one = dataclasses.replace(p, contrast_families=("navigation-n4",))  # the contrast on one family only
    assert waiting(one, {"best": None}) == 2 + 1
    assert {j.scenario for j in jobs_for(one, root) if j.tag.startswith("timedrain")} == {"navigation-n4"}
    with pytest.raises(ConfigError, match=r"^contrast_families: 'navigation-n7' is not a family of profile t"):
        jobs_for(dataclasses.replace(p, contrast_families=("navigation-n7",)), root)


def test_a_profile_with_two_families_gets_one_report_per_family_from_its_own_runs(fixture_runs, tmp_path):
    import dataclasses

    from fleetbench.bench.reproduce import figures_for

    p = dataclasses.replace(profile("quick"), more_families=(("navigation-scarce-n7", ()),))
    early = figures_for(p, fixture_runs, tmp_path / "early", deploy=None)  # a matrix part of the way
    assert set(early) == {"navigation-n7", "headline"} and not (tmp_path / "early" / "navigation-scarce-n7").exists()
    for algo, seed in (("mappo", 0), ("mappo", 1), ("sea-mappo", 0), ("sea-mappo", 1)):
        _write_run(fixture_runs, algo, "navigation-scarce-n7", seed, 7,
                   [(0.1, 0.3, 0.2), (0.3, 0.2, 0.2), (0.5, 0.1, 0.2), (0.6, 0.1, 0.2)], 50)
    res = figures_for(p, fixture_runs, tmp_path / "out", deploy=None)
    assert set(res) == {"navigation-n7", "navigation-scarce-n7", "headline"}
    assert res["navigation-n7"]["runs"] == 5 and res["navigation-scarce-n7"]["runs"] == 4
    slack = (tmp_path / "out" / "navigation-n7" / "REPORT.md").read_text()
    binding = (tmp_path / "out" / "navigation-scarce-n7" / "REPORT.md").read_text()
    assert "navigation-scarce-n7" not in slack and "`navigation-scarce-n7`" in binding
    both = Path(res["headline"]).read_text()  # the headline across the families, beside their folders
    assert Path(res["headline"]) == tmp_path / "out" / "REPORT.md"
    assert "| question | `navigation-n7` | `navigation-scarce-n7` |" in both and "Generated from 9 run directories" in both
    assert "picked from the finished main runs" not in both  # nothing picked yet
    (fixture_runs / "picks.json").write_text(json.dumps({"masking": {"arm": "sea-mappo", "rule": "the rule",
                                                                     "scores": {"sea-mappo": 0.7, "mappo": 0.61}}}))
    both = Path(figures_for(p, fixture_runs, tmp_path / "out", deploy=None)["headline"]).read_text()
    assert "picked from the finished main runs, by one rule (the rule): the best masking arm `sea-mappo` " \
           "(`sea-mappo` 0.700, `mappo` 0.610)" in both


def test_figures_without_out_write_next_to_the_runs_not_over_the_committed_answer(fixture_runs):
    p = subprocess.run([sys.executable, "-m", "fleetbench", "figures", "--runs", str(fixture_runs)], capture_output=True,
                       text=True, cwd=Path(__file__).parents[1])
    assert p.returncode == 0, p.stderr
    assert (fixture_runs / "figures" / "REPORT.md").is_file()


def test_paper_figures_are_what_the_committed_runs_regenerate_byte_for_byte(tmp_path):
    """Issue 16: paper_figures/ is exactly what `fleetbench figures --runs results/standard` writes
    from the finished runs a fresh clone holds: every table, figure and REPORT.md, byte for byte,
    and no other output of ours lies there (parity_* comes from `bench parity`)."""
    root = Path(__file__).parents[1]
    src, runs = root / "results" / "standard", tmp_path / "standard"
    try:  # the runs git holds (a matrix may be finishing more in this working tree)
        listed = subprocess.run(["git", "ls-files", "results/standard"], cwd=root, capture_output=True, text=True,
                                check=True).stdout.split()
        dones = [root / f for f in listed if f.endswith("/DONE")]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: every finished run
        dones = sorted(src.glob("**/DONE"))
    for done in dones:  # the committed files of each finished run
        d = runs / done.parent.relative_to(src)
        d.mkdir(parents=True)
        for name in ("config.json", "metrics.jsonl", "DONE"):
            shutil.copyfile(done.parent / name, d / name)
    assert len(list(runs.glob("**/DONE"))) >= 14
    out = tmp_path / "figs"
    result = regenerate(runs, out, profile="standard", deploy=root / "results" / "deploy.json", strict=True)
    assert result["stale"] == [] and result["deploy"] is not None
    committed = root / "paper_figures"
    written = sorted(p.name for p in out.iterdir())
    for name in written:
        assert (committed / name).is_file() and (committed / name).read_bytes() == (out / name).read_bytes(), (
            f"paper_figures/{name} is not what results/standard regenerates: "
            "run `fleetbench figures --runs results/standard --finished-only` and commit paper_figures/")
    others = [p.name for p in committed.iterdir() if p.name not in written and not (p.name == "answer" and p.is_dir())]
    assert all(n == "README.md" or n.startswith("parity_") for n in others), others  # answer/: the v2 profile's


def test_bad_input(tmp_path):
    with pytest.raises(ConfigError, match="profile: unknown name"):
        profile("huge")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match="no fleetbench run directories"):
        read_runs(empty)
    (empty / "foreign").mkdir()
    (empty / "foreign" / "config.json").write_text('{"something": "else"}')
    with pytest.raises(ConfigError, match="no fleetbench run directories"):
        read_runs(empty)
    p = subprocess.run([sys.executable, "-m", "fleetbench", "figures", "--runs", str(empty)], capture_output=True,
                       text=True, cwd=Path(__file__).parents[1])
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1


def test_report_headings_end_at_a_sentence_not_at_a_decimal_point_and_one_seed_says_so():
    from fleetbench.analysis.stats import fmt_mean_std, mean_std

    report = (Path(__file__).parents[1] / "paper_figures" / "REPORT.md").read_text()
    heads = [ln for ln in report.splitlines() if ln.startswith("## Probability of improvement")]
    assert heads and all(h.rstrip().endswith(")") for h in heads), heads
    assert fmt_mean_std(*mean_std([0.5])) == "0.500 (1 seed)" and fmt_mean_std(*mean_std([0.5]), pct=True) == "50.0 (1 seed)"
    assert fmt_mean_std(*mean_std([0.4, 0.6])) == "0.500 ± 0.141"


def test_every_registered_arm_gets_its_own_colour_and_marker():
    """No two registered algorithms share a colour or a marker, and a variant differs from its
    algorithm's main arm, so identical curves or points still show every arm (issue 28)."""
    from fleetbench.algorithms import algorithm_names
    from fleetbench.analysis.figures import style

    names = algorithm_names()
    assert len({style(a)["color"] for a in names}) == len(names)
    assert len({style(a)["marker"] for a in names}) == len(names)
    for tag in ("invariant", "mask-only", "timedrain"):
        assert (style(f"sea-mappo/{tag}")["ls"], style(f"sea-mappo/{tag}")["marker"]) != (style("sea-mappo")["ls"], style("sea-mappo")["marker"])


def test_tables_say_n_a_and_1_seed_instead_of_nan_and_plus_minus_zero(tmp_path):
    """Smoke-sized runs: no training episode finished in a rollout (no train_* rows) and one seed.
    Table 6 says n/a, not nan; the cumulative rows say "(1 seed)", not "+- 0"; Table 7 names where
    each row is counted (issue 28)."""
    root = tmp_path / "runs"
    for algo in ("mappo", "sea-mappo"):
        d = _write_run(root, algo, "navigation-n7", 0, 7, [(0.2, 0.1, 0.5), (0.4, 0.0, 0.6)], 3)
        rows = [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines()]
        for r in rows:
            r.pop("train_goal_completion", None), r.pop("train_depletion_rate", None)
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    runs = read_runs(root)
    from fleetbench.analysis.report import _seed_caveat

    assert _seed_caveat(runs).startswith("Seeds per arm and scenario here: 1. One seed gives no interval")  # counted
    t6, t7 = table6(runs), table7(runs)
    cells = [c for t in (t6, t7) for row in t.rows for c in row[1:]]
    assert not any("nan" in str(c) for c in cells), cells
    assert "n/a" in t6.rows[3][1] and "(1 seed)" in t7.rows[2][1] and "±" not in t7.rows[2][1]
    labels = [row[0] for row in t7.rows]
    assert "greedy evaluations" in labels[0] and "greedy evaluations" in labels[1] and "training rollouts" in labels[2]
    assert "greedy evaluations made during training" in t7.caption and "training rollouts" in t7.caption
    from fleetbench.analysis.report import _mci

    assert _mci([912]) == "912 (1 seed)" and _mci([0.5, 0.7]).startswith("0.6 [")  # the report's bullets too


def test_pareto_count_axis_starts_at_zero_and_the_legend_is_outside(tmp_path):
    """All arms at 0 depletions: the x axis is a count from 0 (not -0.04..0.04) and the legend sits
    beside the axes, never over a point (issue 28)."""
    from fleetbench.analysis.figures import _constraint_figures, pyplot
    from fleetbench.analysis.tables import _algos, group

    root = tmp_path / "runs"
    for algo in ("mappo", "sea-mappo", "mappo-lag"):
        _write_run(root, algo, "navigation-n7", 0, 7, [(0.5, 0.0, 0.6), (0.9, 0.0, 0.7)], 0)
    runs = read_runs(root)
    g = group(runs, "navigation-n7")
    plt = pyplot()
    figs = []
    orig = plt.close
    plt.close = lambda fig=None: figs.append(fig)  # keep the figures to look at them
    try:
        _constraint_figures(plt, runs, g, _algos(runs), "navigation-n7", tmp_path)
    finally:
        plt.close = orig
    ax = figs[-1].axes[0]
    lo, hi = ax.get_xlim()
    assert -0.05 <= lo < 0 and hi >= 1.0
    leg = ax.get_legend()
    assert leg is not None and leg.get_bbox_to_anchor().x0 > ax.get_window_extent().x1 - 1


def test_identical_curves_are_drawn_so_that_every_arm_shows(tmp_path):
    """Equal configs at a tiny budget trace the same curve: an arm with others drawn on top of it
    gets a wider line and larger markers; arms whose curves differ keep the normal width."""
    from fleetbench.analysis.figures import _curves, pyplot
    from fleetbench.analysis.tables import group

    root = tmp_path / "runs"
    for algo in ("ea-mappo", "mappo-lag", "mappo-pidlag"):
        _write_run(root, algo, "navigation-n7", 0, 7, [(0.5, 0.1, 0.6), (0.9, 0.0, 0.7)], 1)
    _write_run(root, "mappo", "navigation-n7", 0, 7, [(0.3, 0.2, 0.6), (0.6, 0.1, 0.7)], 1)
    runs = read_runs(root)
    fig, ax = pyplot().subplots()
    _curves(ax, group(runs, "navigation-n7"), "depletion_rate", ["mappo", "ea-mappo", "mappo-lag", "mappo-pidlag"])
    widths = [line.get_linewidth() for line in ax.get_lines()]
    assert widths[0] == widths[3] and widths[1] > widths[2] > widths[3], widths


def test_the_answer_figures_are_what_its_committed_runs_regenerate_byte_for_byte(tmp_path):
    """Issue 26, item 6: paper_figures/answer/ (one folder per scenario family and the headline
    REPORT.md) is exactly what `fleetbench figures --runs results/answer --finished-only` writes from
    the finished runs git holds (and the picks). Skipped, saying so, until the first answer runs are committed."""
    from fleetbench.bench.reproduce import figures_for

    root = Path(__file__).parents[1]
    src, runs = root / "results" / "answer", tmp_path / "answer"
    try:
        listed = subprocess.run(["git", "ls-files", "results/answer"], cwd=root, capture_output=True, text=True,
                                check=True).stdout.split()
        dones = [root / f for f in listed if f.endswith("/DONE")]
        picked = "results/answer/picks.json" in listed
    except (OSError, subprocess.CalledProcessError):
        dones, picked = sorted(src.glob("**/DONE")), (src / "picks.json").is_file()
    if not dones:
        pytest.skip("no finished answer run is committed yet (results/answer)")
    for done in dones:
        d = runs / done.parent.relative_to(src)
        d.mkdir(parents=True)
        for name in ("config.json", "metrics.jsonl", "DONE"):
            shutil.copyfile(done.parent / name, d / name)
    if picked:  # the roles' picks, once made: the headline names them
        shutil.copyfile(src / "picks.json", runs / "picks.json")
    out = tmp_path / "figs"
    figures_for(profile("answer"), runs, out, deploy=root / "results" / "deploy.json", finished_only=True)
    committed = root / "paper_figures" / "answer"
    written = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert Path("REPORT.md") in written
    for rel in written:
        assert (committed / rel).is_file() and (committed / rel).read_bytes() == (out / rel).read_bytes(), (
            f"paper_figures/answer/{rel} is not what results/answer regenerates: run `fleetbench figures --runs "
            "results/answer --finished-only` and commit paper_figures/answer/")
    assert sorted(p.relative_to(committed) for p in committed.rglob("*") if p.is_file()) == written
    # the deployment of the shipped policies is written once, beside the headline, not into a family
    assert Path("table9_deploy.md") in written and not any(r.name.startswith(("fig8", "table9")) for r in written
                                                            if len(r.parts) > 1)
    assert "[`table9_deploy.md`](table9_deploy.md)" in (committed / "REPORT.md").read_text()


def test_reproduce_trains_the_picked_arm_in_the_same_sitting(tmp_path, monkeypatch):
    """The real loop (tiny runs): the main runs train, the role is picked from them by the tuning
    objective, its scaling run follows in the same call, and nothing is left to train."""
    from fleetbench.bench import reproduce as rp
    from fleetbench.bench.studies import _last3
    from fleetbench.common.rundir import RunDir

    p = rp.Profile("picktest", "navigation-n4", (0,), 40, TINY, ("navigation-n7",),
                   arms=(("ea-mappo", "", {}), ("sea-mappo", "", {})), picks=(("best", ("ea-mappo", "sea-mappo")),),
                   scaling_arm=("@best", "", {}), scaling_seeds=1)
    monkeypatch.setitem(rp.PROFILES, "picktest", p)
    runs, out = tmp_path / "runs", tmp_path / "figs"
    res = rp.reproduce("picktest", str(runs), str(out), workers=1, echo=lambda line: None)
    score = {a: _last3(RunDir(runs / a / "navigation-n4" / "seed0").read_log()) for a in ("ea-mappo", "sea-mappo")}
    best = max(("ea-mappo", "sea-mappo"), key=lambda a: (score[a], a == "ea-mappo"))
    assert res["picks"] == {"best": best} and res["waiting"] == 0 and res["ran"] == 3
    assert json.loads((runs / "picks.json").read_text())["best"]["scores"] == pytest.approx(score)
    assert RunDir(runs / best / "navigation-n7" / "seed0").done() is not None
    left = rp.plan(p, str(runs))  # what a second call would train: nothing
    assert (left["jobs"], left["done"], left["new"], left["partial"], left["waiting"]) == (3, 3, 0, 0, 0)
