"""The paper's tables (4-8, 10) and the masking-versus-Lagrangian table, from run directories.

Each table is a list of rows (dicts) plus a caption; ``write_table`` renders Markdown and CSV.
Per-run quantities come from the evaluation rows (greedy, separate test environments) unless a
name says "training".
"""

from __future__ import annotations

import csv
import io
from collections import defaultdict
from pathlib import Path

import numpy as np

from .runs import Run
from .stats import bootstrap_mean_ci, fmt_ci, fmt_mean_std, mean_std, stratified_bootstrap_ci

__all__ = ["ALGO_ORDER", "main_scenario", "group", "steps_to", "converged", "table4", "table5", "table6", "table7",
           "table8", "table10", "table_masking_vs_lagrangian", "table_probability_of_improvement", "write_table",
           "Table", "arm_of", "by_fleet_size", "handling", "constraint_arm", "masking_arm", "replacement_arm", "lagrangian_arm",
           "constraint_kinds", "scaling_arm", "sweep_points", "phase_table", "phase_mean",
           "PHASES"]

#: The order the built-in arms are presented in (each algorithm, then its variants); any other arm,
#: a plugin's, follows alphabetically. Presentation only: what an arm is comes from its runs' traits.
ALGO_ORDER = ["mappo", "ea-mappo", "sea-mappo", "mappo-lag", "mappo-pidlag"]


def handling(runs: list[Run]) -> str:
    """How the arm of ``runs`` handles the battery constraint, as its runs record it (their traits):
    "none", "mask", "replacement" (Krasowski et al.'s taxonomy: the safety layer replaces a
    rejected move) or "lagrangian"."""
    return runs[0].traits["constraint"] if runs else "none"


def masking_arm(runs: list[Run]) -> bool:
    return handling(runs) == "mask"


def replacement_arm(runs: list[Run]) -> bool:
    return handling(runs) == "replacement"


def lagrangian_arm(runs: list[Run]) -> bool:
    return handling(runs) == "lagrangian"


def constraint_arm(runs: list[Run]) -> bool:
    """An arm that handles the battery constraint: by masking, by replacement or by a Lagrange multiplier."""
    return handling(runs) != "none"


def constraint_kinds(arm_runs) -> str:
    """The kinds of constraint handling among the arms (each a list of runs), for titles:
    replacement named when it is there."""
    return ("masking, replacement and Lagrangian" if any(replacement_arm(rs) for rs in arm_runs)
            else "masking versus Lagrangian")


class Table:
    def __init__(self, name: str, caption: str, columns: list[str], rows: list[list], data: dict):
        self.name, self.caption, self.columns, self.rows, self.data = name, caption, columns, rows, data

    def markdown(self) -> str:
        head = "| " + " | ".join(self.columns) + " |\n|" + "|".join("---" for _ in self.columns) + "|\n"
        body = "".join("| " + " | ".join(str(c) for c in r) + " |\n" for r in self.rows)
        return f"**{self.caption}**\n\n{head}{body}"

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(self.columns)
        w.writerows(self.rows)
        return buf.getvalue()


def write_table(t: Table, out_dir: Path) -> None:
    from fleetbench.common import atomic_write_text

    atomic_write_text(out_dir / f"{t.name}.md", t.markdown())
    atomic_write_text(out_dir / f"{t.name}.csv", t.csv())


def _algos(runs: list[Run]) -> list[str]:
    """Arms present: ours in the paper's order (each algorithm, then its variants), plugins after
    them alphabetically."""
    present = {arm_of(r) for r in runs}
    return sorted(present, key=arm_sort_key)


def arm_sort_key(arm: str):
    algo, _, tag = arm.partition("/")
    return (ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER), algo, tag)


def main_scenario(runs: list[Run]) -> str:
    """The scenario with the most algorithms (the comparison matrix), ties broken by N = 7."""
    by = defaultdict(set)
    for r in runs:
        if not r.tag:
            by[r.scenario].add(r.algo)
    return max(by, key=lambda s: (len(by[s]), s == "navigation-n7"))


#: Tags of runs that are not arms of the main comparison: the A.1 grid, a cost-limit sweep, the
#: time-driven contrast, Optuna trials, the precision-parity study.
SIDE_TAGS = ("beta", "limit", "timedrain", "study", "fp32", "bf16", "envelope", "sweep")


def arm_of(run: Run) -> str:
    """The comparison arm a run belongs to: its algorithm, or ``algo/tag`` for a variant
    (``sea-mappo/invariant``: SEA-MAPPO with the invariant mask; ``ea-mappo/mask-only``: masking alone)."""
    return f"{run.algo}/{run.tag}" if run.tag else run.algo


def is_main_arm(run: Run) -> bool:
    return not run.tag.startswith(SIDE_TAGS)


def by_fleet_size(runs: list[Run], scenario: str) -> dict[str, dict[int, list[Run]]]:
    """arm -> N -> runs, for the main arms run at several fleet sizes of ``scenario``'s family
    (navigation-n4/-n7/-n14 for navigation-n7)."""
    fam = scenario.rsplit("-n", 1)[0]
    by: dict[str, dict[int, list[Run]]] = {}
    for r in runs:
        if r.evals and is_main_arm(r) and r.scenario.rsplit("-n", 1)[0] == fam:
            by.setdefault(arm_of(r), {}).setdefault(r.num_agents, []).append(r)
    return {a: ns for a, ns in by.items() if len(ns) > 1}


def group(runs: list[Run], scenario: str | None = None, tag: str | None = None) -> dict[str, list[Run]]:
    """Runs with evaluations by arm. ``tag=None``: every arm of the main comparison (untagged runs
    and variants such as ``sea-mappo/invariant``); a string: only runs with that tag, by algorithm."""
    g = defaultdict(list)
    for r in runs:
        if (scenario is None or r.scenario == scenario) and r.evals:
            if tag is None and is_main_arm(r):
                g[arm_of(r)].append(r)
            elif tag is not None and r.tag == tag:
                g[r.algo].append(r)
    return g


def timedrain_group(runs: list[Run], scenario: str) -> dict[str, list[Run]]:
    """The time-driven contrast's runs by the arm they contrast: tag ``timedrain`` is the arm
    ``algo``, ``timedrain-<t>`` the arm ``algo/<t>`` (``sea-mappo/invariant`` under the time-driven battery)."""
    g = defaultdict(list)
    for r in runs:
        if r.scenario == scenario and r.evals and (r.tag == "timedrain" or r.tag.startswith("timedrain-")):
            t = r.tag[len("timedrain-"):]
            g[f"{r.algo}/{t}" if t else r.algo].append(r)
    return g


def steps_to(run: Run, thr: float) -> int | None:
    for e in run.evals:
        if e["goal_completion"] >= thr:
            return int(e["env_steps"])
    return None


def converged(run: Run, key: str, last: int = 3) -> float:
    """Mean of ``key`` over the last ``last`` evaluations (the run's converged level)."""
    vals = [e[key] for e in run.evals[-last:] if e.get(key) is not None]
    return float(np.mean(vals)) if vals else float("nan")


def at_budget(run: Run, key: str, budget: int) -> float:
    pts = [e for e in run.evals if e["env_steps"] <= budget]
    return float(pts[-1][key]) if pts else float("nan")


def fixed_budget(runs: list[Run]) -> int:
    """The budget every run of a comparison is read at: the longest finished run's steps (the
    profile's budget). Not the shortest: with early stopping that was wherever the first run stopped."""
    finished = [r.env_steps for r in runs if r.done]
    return max(finished) if finished else max(r.env_steps for r in runs)


def reached_budget(run: Run, budget: int) -> bool:
    """A run counts at ``budget`` if it got there, or stopped early (it met its stopping rule, and its
    last evaluation stands for the rest of the budget); a run still under way does not count yet."""
    return run.env_steps >= budget or run.stopped_early


def _budget_caption(runs: list[Run]) -> str:
    steps = sorted({r.env_steps for r in runs})
    return f"budget {steps[0]:,} env steps" if len(steps) == 1 else f"budgets {steps[0]:,}-{steps[-1]:,} env steps"


def _seeds(g: dict[str, list[Run]]) -> str:
    counts = sorted({len(v) for v in g.values()})
    return f"{counts[0]} seed{'s' if counts[0] != 1 else ''}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]} seeds"


def _fmt_steps(x: float | None) -> str:
    if x is None or not np.isfinite(x):
        return "not reached"
    return f"{x / 1e6:.3f} M" if x >= 1e5 else f"{x / 1e3:.1f} k"


def table4(runs: list[Run]) -> Table:
    scen = main_scenario(runs)
    g = group(runs, scen)
    algos = _algos([r for v in g.values() for r in v])
    rows, data = [], {}
    for thr in (0.95, 0.90):
        row = [f"{thr:.0%} Goal Completion"]
        for a in algos:
            vals = [steps_to(r, thr) for r in g[a]]
            reached = [v for v in vals if v is not None]
            data[(thr, a)] = {"mean": float(np.mean(reached)) if reached else None, "reached": len(reached), "of": len(vals)}
            row.append(f"{_fmt_steps(np.mean(reached)) if reached else 'not reached'} ({len(reached)}/{len(vals)} seeds)")
        rows.append(row)
    cap = (f"Table 4. Sample efficiency: environment steps to first reach a greedy goal-completion threshold "
           f"({scen}, {_budget_caption([r for v in g.values() for r in v])}, {_seeds(g)}; mean over the seeds that reached it)")
    return Table("table4_sample_efficiency", cap, ["Threshold"] + algos, rows, data)


def table5(runs: list[Run]) -> Table:
    scen = main_scenario(runs)
    g = group(runs, scen)
    algos = _algos([r for v in g.values() for r in v])
    budget = fixed_budget([r for v in g.values() for r in v])
    data = {a: [at_budget(r, "goal_completion", budget) if reached_budget(r, budget) else float("nan") for r in g[a]]
            for a in algos}
    rows = [["Goal Completion (%), mean ± std"] + [fmt_mean_std(*mean_std(data[a]), pct=True) for a in algos],
            ["Goal Completion (%), IQM [95% CI]"] + [fmt_ci(*stratified_bootstrap_ci([np.array(data[a])]), pct=True)
                                                     for a in algos]]
    cap = (f"Table 5. Task performance at a fixed budget of {budget:,} env steps ({scen}, {_seeds(g)}; "
           f"a run that stopped early counts with its last evaluation)")
    return Table("table5_fixed_budget", cap, ["Metric"] + algos, rows, {"budget": budget, "goal": data})


def table6(runs: list[Run]) -> Table:
    """Stability, each row saying where it is counted: the greedy evaluations, or the training
    episodes of every update (the sampling policy that actually pays the depletions)."""
    scen = main_scenario(runs)
    g = group(runs, scen)
    algos = _algos([r for v in g.values() for r in v])

    def agg(fn):
        return {a: mean_std([fn(r) for r in g[a]]) for a in algos}

    def train(r: Run, key: str) -> list[float]:
        return [u[f"train_{key}"] for u in r.updates if u.get(f"train_{key}") is not None]

    peak = agg(lambda r: max(e["depletion_rate"] for e in r.evals))
    high = agg(lambda r: sum(e["depletion_rate"] > 0.10 for e in r.evals))
    high_train = agg(lambda r: sum(d > 0.10 for d in train(r, "depletion_rate")))
    gstd = agg(lambda r: float(np.std(train(r, "goal_completion"))) if train(r, "goal_completion") else float("nan"))
    dstd = agg(lambda r: float(np.std(train(r, "depletion_rate"))) if train(r, "depletion_rate") else float("nan"))
    nev = {a: int(np.mean([len(r.evals) for r in g[a]])) for a in algos}
    nup = {a: int(np.mean([len(r.updates) for r in g[a]])) for a in algos}
    rows = [["Peak Depletion Rate (evaluation)"] + [fmt_mean_std(*peak[a]) for a in algos],
            ["Evaluation Points with >10% Depletion"] + [f"{high[a][0]:.1f} of {nev[a]}" for a in algos],
            ["Training Updates with >10% Depletion"] + [f"{high_train[a][0]:.1f} of {nup[a]}" for a in algos],
            ["Goal Completion Std (Training episodes)"] + [_num(gstd[a][0]) for a in algos],
            ["Depletion Rate Std (Training episodes)"] + [_num(dstd[a][0]) for a in algos]]
    cap = (f"Table 6. Training stability ({scen}, {_seeds(g)}; mean over seeds). Evaluation rows: the greedy "
           f"evaluations. Training rows: the episodes that finished in each update's rollout (sampling policy); a "
           f"count is per seed, so the paper's 1,511 (a total over its runs) compares with our count x seeds only "
           f"when both count the same unit; n/a: no training episode finished in any update's rollout, as on a "
           f"budget shorter than an episode)")
    return Table("table6_stability", cap, ["Metric"] + algos, rows,
                 {"peak": peak, "high": high, "high_train": high_train, "goal_std": gstd, "depl_std": dstd})


def table_probability_of_improvement(runs: list[Run]) -> Table | None:
    """P(row arm better than column arm) over seeds, with 95% CIs: on goal completion at the end
    of training and on cumulative training depletions (fewer is better), for every pair of the
    arms that handle the battery constraint and MAPPO."""
    from .stats import probability_of_improvement

    scen = main_scenario(runs)
    g = group(runs, scen)
    arms = [a for a in _algos([r for v in g.values() for r in v]) if constraint_arm(g[a]) or a == "mappo"]
    if len(arms) < 2:
        return None
    gc = {a: [converged(r, "goal_completion") for r in g[a]] for a in arms}
    cum = {a: [r.cum_depletions for r in g[a]] for a in arms}
    rows, data = [], {}
    for i, a in enumerate(arms):
        for b in arms[i + 1:]:
            p_gc = probability_of_improvement(gc[a], gc[b])
            p_dep = probability_of_improvement(cum[a], cum[b], higher_is_better=False)
            data[(a, b)] = {"goal_completion": p_gc, "fewer_depletions": p_dep}
            rows.append([f"{a} vs {b}", fmt_ci(*p_gc), fmt_ci(*p_dep)])
    cap = (f"Probability of improvement P(first arm better than second) over seeds, 95% bootstrap CI ({scen}, "
           f"{_seeds(g)}; rliable's definition, ties count half; 0.5 = no difference; a CI excluding 0.5 is a "
           f"difference at this number of seeds)")
    return Table("table_probability_of_improvement", cap,
                 ["Pair", "Goal completion (end of training)", "Fewer cumulative training depletions"], rows, data)


def table7(runs: list[Run]) -> Table:
    scen = main_scenario(runs)
    g = group(runs, scen)
    algos = _algos([r for v in g.values() for r in v])
    mdep = {a: mean_std([np.mean([e["depletion_rate"] for e in r.evals]) for r in g[a]]) for a in algos}
    mgc = {a: mean_std([np.mean([e["goal_completion"] for e in r.evals]) for r in g[a]]) for a in algos}
    cum = {a: mean_std([r.cum_depletions for r in g[a]]) for a in algos}
    base = cum.get("mappo", (float("nan"),))[0]
    red = {a: (1 - cum[a][0] / base) if base and np.isfinite(base) and a != "mappo" else None for a in algos}
    rows = [["Mean Depletion Rate (All Training: greedy evaluations)"] + [_num(mdep[a][0]) for a in algos],
            ["Mean Goal Completion (All Training: greedy evaluations)"]
            + [_num(100 * mgc[a][0], 1) + ("%" if np.isfinite(mgc[a][0]) else "") for a in algos],
            ["Cumulative Training Depletions (training rollouts)"] + [fmt_mean_std(*cum[a], digits=0) for a in algos],
            ["Cumulative Depletion Reduction vs MAPPO (training rollouts)"]
            + ["-" if red[a] is None else f"{100 * red[a]:.1f}%" for a in algos]]
    cap = (f"Table 7. Cumulative training metrics ({scen}, {_seeds(g)}). The two \"All Training\" rows (the paper's "
           f"names) average the greedy evaluations made during training (64 test episodes each); the two "
           f"cumulative rows count the robots lost in the training rollouts (the sampling policy), which is "
           f"where a constraint is paid while learning")
    return Table("table7_cumulative", cap, ["Metric"] + algos, rows, {"mean_depl": mdep, "mean_goal": mgc, "cum": cum, "reduction": red})


CONVERGED = [("goal_completion", "Goal Completion (%)", True), ("mean_battery", "Mean Final Battery", False),
             ("battery_variance", "Battery Variance", False), ("readiness", "Fleet Readiness (%)", True)]


def table8(runs: list[Run]) -> Table:
    scen = main_scenario(runs)
    g = group(runs, scen)
    algos = _algos([r for v in g.values() for r in v])
    rows, data = [], {}
    for key, label, pct in CONVERGED:
        vals = {a: [converged(r, key) for r in g[a]] for a in algos}
        data[key] = vals
        rows.append([label] + [fmt_mean_std(*mean_std(vals[a]), pct=pct) for a in algos])
        rows.append([f"{label}, IQM [95% CI]"] + [fmt_ci(*stratified_bootstrap_ci([np.array(vals[a])]), pct=pct) for a in algos])
    cap = f"Table 8. Results at the end of training (mean of the last 3 evaluations; mean ± std over seeds; {scen}, {_seeds(g)})"
    return Table("table8_converged", cap, ["Metric"] + algos, rows, data)


def sweep_points(runs: list[Run], scen: str) -> dict[str, list[tuple[float, list[Run]]]]:
    """The cost-limit sweep per algorithm: (limit per robot-episode, runs), the untagged arm at its
    configured limit included, in increasing limit; only algorithms with a ``limit...`` run."""
    sweep = sorted({r.tag for r in runs if r.scenario == scen and r.tag.startswith("limit")})
    main = group(runs, scen)
    out = {}
    for algo in sorted({r.algo for r in runs if r.tag in sweep}):
        pts = []
        default = main.get(algo, [])
        lim = default[0].config.get("algo_config", {}).get("cost_limit") if default else None
        if lim is not None:
            pts.append((float(lim), default))
        for t in sweep:
            rs = [r for r in runs if r.algo == algo and r.tag == t and r.scenario == scen and r.evals]
            if rs:
                pts.append((float(t[len("limit"):]), rs))
        out[algo] = sorted(pts, key=lambda p: p[0])
    return out


def scaling_arm(runs: list[Run]) -> str:
    """The SEA-MAPPO arm run at the most fleet sizes (the untagged one on a tie): the scaling study's."""
    sizes = defaultdict(set)
    for r in runs:
        if r.algo == "sea-mappo" and r.evals and is_main_arm(r):
            sizes[arm_of(r)].add(r.num_agents)
    return max(sizes, key=lambda a: (len(sizes[a]), a == "sea-mappo")) if sizes else "sea-mappo"


def table10(runs: list[Run]) -> Table:
    arm = scaling_arm(runs)
    sea = [r for r in runs if arm_of(r) == arm and r.evals]
    by_n = defaultdict(list)
    for r in sea:
        by_n[r.num_agents].append(r)
    ns = sorted(by_n)
    rows, data = [], {}
    for key, label, pct in CONVERGED:
        vals = {n: [converged(r, key) for r in by_n[n]] for n in ns}
        data[key] = vals
        rows.append([label] + [fmt_mean_std(*mean_std(vals[n]), pct=pct) for n in ns])
    inf = {n: mean_std([converged(r, "fleet_inference_ms_per_step") for r in by_n[n]]) for n in ns}
    data["inference"] = inf
    rows.append(["Inference Time (ms/step)"] + [f"{inf[n][0]:.2f}" for n in ns])
    cap = (f"Table 10. SEA-MAPPO ({arm}) across fleet sizes (end of training; {_seeds(by_n) if by_n else '0 seeds'}; inference: "
           f"one fleet's actor step on this machine's CPU)")
    return Table("table10_scaling", cap, ["Metric"] + [f"N = {n}" for n in ns], rows, data)


def table_masking_vs_lagrangian(runs: list[Run]) -> Table:
    scen = main_scenario(runs)
    g = group(runs, scen)
    algos = [a for a in _algos([r for v in g.values() for r in v]) if constraint_arm(g[a])]
    cum = {a: mean_std([r.cum_depletions for r in g[a]]) for a in algos}
    sat = {a: mean_std([np.mean([e["depletion_rate"] == 0 for e in r.evals]) for r in g[a]]) for a in algos}
    ret = {a: mean_std([converged(r, "return") for r in g[a]]) for a in algos}
    s90 = {a: [steps_to(r, 0.9) for r in g[a]] for a in algos}
    lam = {a: mean_std([r.updates[-1].get("lambda") for r in g[a] if r.updates]) for a in algos}
    rows = [["Cumulative Training Depletions"] + [fmt_mean_std(*cum[a], digits=0) for a in algos],
            ["Constraint Satisfaction (eval points with zero depletion)"] + [f"{100 * sat[a][0]:.1f}%" for a in algos],
            ["Final Return (greedy; each method's own reward, not comparable across methods)"] + [fmt_mean_std(*ret[a], digits=2) for a in algos],
            ["Steps to 90% Goal Completion"] + [
                f"{_fmt_steps(np.mean([v for v in s90[a] if v is not None])) if any(v is not None for v in s90[a]) else 'not reached'}"
                f" ({sum(v is not None for v in s90[a])}/{len(s90[a])})" for a in algos],
            ["Final Lambda"] + ["-" if not np.isfinite(lam[a][0]) else f"{lam[a][0]:.3f}" for a in algos]]
    kinds = constraint_kinds([g[a] for a in algos])
    cap = (f"{kinds[0].upper()}{kinds[1:]} constraint handling (not in the paper; {scen}, {_seeds(g)}; the same reward "
           f"terms except SEA-MAPPO's safety shaping" + (" and the replacement penalty"
                                                         if any(a.startswith("mappo-replace-penalty") for a in algos) else "") + ")")
    return Table("table_masking_vs_lagrangian", cap, ["Metric"] + algos, rows,
                 {"cum": cum, "satisfaction": sat, "return": ret, "steps90": s90, "lambda": lam})


def table_a1_grid(runs: list[Run]) -> Table | None:
    """Appendix A.1: EA-MAPPO over beta x gamma_b (runs tagged ``beta<B>-gammab<G>``)."""
    grid = [r for r in runs if r.algo == "ea-mappo" and r.tag.startswith("beta") and r.evals]
    if not grid:
        return None
    rows, data = [], {}
    for r in sorted(grid, key=lambda r: r.tag):
        b, gb = r.tag[4:].split("-gammab")
        gc, var = converged(r, "goal_completion"), converged(r, "battery_variance")
        data[(float(b), float(gb))] = {"goal_completion": gc, "battery_variance": var}
        rows.append([b, gb, f"{100 * gc:.1f}%", f"{var:.4f}", f"{r.env_steps:,}"])
    cap = "Appendix A.1. EA-MAPPO reward-weight grid (end of training; the paper selected beta = 0.4, gamma_b = 0.2)"
    return Table("tableA1_grid", cap, ["beta", "gamma_b", "Goal Completion", "Battery Variance", "Steps"], rows, data)


#: Phases of training by the share of the run's updates: (name, start, end).
PHASES = (("first quarter", 0.0, 0.25), ("last half", 0.5, 1.0), ("last quarter", 0.75, 1.0))


def phase_mean(run: Run, key: str, lo: float, hi: float) -> float:
    """Episode-weighted mean of the training rollouts' ``key`` over the updates in [lo, hi) of the
    run's updates (``hi = 1`` includes the last): per robot-episode for a per-episode share such
    as ``train_depletion_rate``. NaN where no episode finished in the phase."""
    rows = run.updates
    n = len(rows)
    pick = [r for i, r in enumerate(rows) if lo * n <= i < hi * n or (hi >= 1.0 and i == n - 1)]
    w = np.array([r.get("episodes", 0) or 0 for r in pick], dtype=float)
    v = np.array([r.get(key) if r.get(key) is not None else np.nan for r in pick], dtype=float)
    ok = (w > 0) & np.isfinite(v)
    return float(np.sum(w[ok] * v[ok]) / np.sum(w[ok])) if ok.any() else float("nan")


def _num(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}f}" if np.isfinite(x) else "n/a"


def _seed_cell(xs: list[float], digits: int = 3) -> str:
    """Mean over seeds and, with few seeds, each seed's value (no interval pretends to more)."""
    xs = [x for x in xs if np.isfinite(x)]
    if not xs:
        return "n/a"
    if len(xs) == 1:
        return f"{xs[0]:.{digits}f} (1 seed)"
    if len(xs) <= 3:
        return f"{np.mean(xs):.{digits}f} (" + ", ".join(f"{x:.{digits}f}" for x in xs) + ")"
    m, lo, hi = bootstrap_mean_ci(xs)
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def phase_table(runs: list[Run]) -> Table:
    """Per scenario and arm: goal completion and depletions per robot-episode of the training
    rollouts by phase of training, the last greedy evaluation, and the depletions paid in all."""
    cols = ["scenario", "arm", "seeds", "env steps", "training goal completion, last quarter"] + \
        [f"training depletions per robot-episode, {p}" for p, _, _ in PHASES] + \
        ["greedy eval at the end: goal completion", "greedy eval: depletion", "cumulative depletions"]
    rows, data = [], {}
    by = defaultdict(list)
    for r in runs:
        if r.updates:
            by[(r.scenario, arm_of(r))].append(r)
    for (scen, arm) in sorted(by, key=lambda k: (k[0], arm_sort_key(k[1]))):
        g = sorted(by[(scen, arm)], key=lambda r: r.seed)
        cells = {"completion_last_quarter": [phase_mean(r, "train_goal_completion", 0.75, 1.0) for r in g]}
        for p, lo, hi in PHASES:
            cells[f"depletion_{p}"] = [phase_mean(r, "train_depletion_rate", lo, hi) for r in g]
        cells["eval_completion"] = [r.evals[-1]["goal_completion"] if r.evals else float("nan") for r in g]
        cells["eval_depletion"] = [r.evals[-1]["depletion_rate"] if r.evals else float("nan") for r in g]
        cells["cum_depletions"] = [r.cum_depletions for r in g]
        data[(scen, arm)] = cells
        steps = sorted({r.env_steps for r in g})
        rows.append([scen, arm, ", ".join(str(r.seed) for r in g), "/".join(f"{s:,}" for s in steps),
                     _seed_cell(cells["completion_last_quarter"])]
                    + [_seed_cell(cells[f"depletion_{p}"], 4) for p, _, _ in PHASES]
                    + [_seed_cell(cells["eval_completion"]), _seed_cell(cells["eval_depletion"], 4),
                       _seed_cell(cells["cum_depletions"], 0)])
    caption = ("Training by phase: the training rollouts' goal completion (environment v2: parked at the end, "
               "not lost) and depletions per robot-episode in each phase (share of the run's updates, "
               "episode-weighted), then the last greedy evaluation; cells: mean over seeds (each seed's value "
               "for 2-3 seeds, a 95% bootstrap interval for more)")
    return Table("table_phases", caption, cols, rows, data)
