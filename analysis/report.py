"""REPORT.md: the paper's numbers and ours side by side, table by table, and the headline claims."""

from __future__ import annotations

import re

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .rules import (TIE, best_words, converged_verdict, difference, energy_per_goal, lagrangian_runs, legend, order, phase_claim,
                    plateau, ranking, ranking_change)
from .runs import Run
from .tables import (_budget_caption, converged, Table, group, main_scenario, table4, table5, table6, table7, table8, table10, table_a1_grid,
                     table_masking_vs_lagrangian, table_probability_of_improvement, write_table)

PAPER = {
    "table4_sample_efficiency": ("Threshold | MAPPO | EA-MAPPO | SEA-MAPPO",
                                 ["95% Goal Completion | 9.36 M | 10.21 M | 0.49 M", "90% Goal Completion | 5.65 M | 6.08 M | 0.49 M"]),
    "table5_fixed_budget": ("Metric (at 10 M steps) | MAPPO | EA-MAPPO | SEA-MAPPO", ["Goal Completion (%) | 81.5 | 91.6 | 100.0"]),
    "table6_stability": ("Metric | MAPPO | EA-MAPPO | SEA-MAPPO",
                         ["Peak Depletion Rate | 0.491 | 0.455 | 0.375", "Eval Points with >10% Depletion | 1511 | 359 | 50",
                          "Goal Completion Std (Training) | 0.339 | 0.286 | 0.159",
                          "Depletion Rate Std (Training) | 0.076 | 0.043 | 0.017"]),
    "table7_cumulative": ("Metric | MAPPO | EA-MAPPO | SEA-MAPPO",
                          ["Mean Depletion Rate (All Training) | 0.052 | 0.018 | 0.004",
                           "Mean Goal Completion (All Training) | 61.2% | 70.6% | 95.5%",
                           "Cumulative Depletion Reduction | - | 65.8% | 93.2%"]),
    "table8_converged": ("Metric (5 seeds, at convergence) | MAPPO | EA-MAPPO | SEA-MAPPO",
                         ["Goal Completion (%) | 99.3 ± 0.7 | 98.7 ± 0.7 | 100.0 ± 0.0",
                          "Mean Final Battery | 0.727 ± 0.038 | 0.760 ± 0.032 | 0.809 ± 0.026",
                          "Battery Variance | 0.047 ± 0.008 | 0.052 ± 0.006 | 0.032 ± 0.002",
                          "Fleet Readiness (%) | 94.6 ± 3.0 | 96.7 ± 1.4 | 99.8 ± 0.1"]),
    "table10_scaling": ("Metric | N = 4 | N = 7 | N = 14",
                        ["Goal Completion (%) | 100.0 ± 0.0 | 100.0 ± 0.0 | 100.0 ± 0.0",
                         "Mean Final Battery | 0.801 ± 0.034 | 0.809 ± 0.026 | 0.730 ± 0.035",
                         "Battery Variance | 0.037 ± 0.005 | 0.032 ± 0.002 | 0.044 ± 0.002",
                         "Fleet Readiness (%) | 100.0 ± 0.0 | 99.8 ± 0.1 | 98.6 ± 0.4",
                         "Inference Time (ms/step) | 2.8 | 4.6 | 9.1"]),
}


_FIRST_SENTENCE = re.compile(r"\.(?:\s|$)")


def _paper_md(name: str) -> str:
    if name not in PAPER:
        return "_Not in the paper._\n"
    head, rows = PAPER[name]
    cols = head.count("|") + 1
    return f"| {head} |\n|" + "|".join("---" for _ in range(cols)) + "|\n" + "".join(f"| {r} |\n" for r in rows)


def claims(runs: list[Run], tabs: dict[str, Table]) -> list[tuple[str, str, str]]:
    """(claim, verdict, evidence) for the paper's headline claims, at our budget."""
    out = []
    t4, t5, t7, t8 = (tabs[k].data for k in ("table4_sample_efficiency", "table5_fixed_budget", "table7_cumulative",
                                              "table8_converged"))
    s_sea, s_map = t4.get((0.95, "sea-mappo")), t4.get((0.95, "mappo"))
    if s_sea and s_map:
        if s_sea["mean"] is None and s_map["mean"] is None:
            out.append(("SEA-MAPPO reaches 95% goal completion 19x faster than MAPPO",
                        "inconclusive (neither reached 95% within the budget)",
                        f"SEA-MAPPO {s_sea['reached']}/{s_sea['of']} seeds, MAPPO {s_map['reached']}/{s_map['of']} seeds"))
        elif s_sea["mean"] is None:
            out.append(("SEA-MAPPO reaches 95% goal completion 19x faster than MAPPO", "does not hold",
                        f"MAPPO reached 95% ({s_map['reached']}/{s_map['of']} seeds) and SEA-MAPPO did not "
                        f"({s_sea['reached']}/{s_sea['of']} seeds) within the budget"))
        elif s_map["mean"] is None:
            out.append(("SEA-MAPPO reaches 95% goal completion 19x faster than MAPPO", "holds qualitatively",
                        f"SEA-MAPPO reached 95% at {s_sea['mean']:,.0f} steps ({s_sea['reached']}/{s_sea['of']} seeds); "
                        f"MAPPO never did within the budget, so the ratio is at least "
                        f"{max(r.env_steps for r in group(runs, main_scenario(runs))['mappo']) / s_sea['mean']:.1f}x"))
        else:
            ratio = s_map["mean"] / s_sea["mean"]
            out.append(("SEA-MAPPO reaches 95% goal completion 19x faster than MAPPO",
                        "holds" if ratio >= 10 else ("holds qualitatively" if ratio > 1 else "does not hold"),
                        f"ratio {ratio:.1f}x ({s_map['mean']:,.0f} vs {s_sea['mean']:,.0f} steps)"))
    g_main = group(runs, main_scenario(runs))
    if "sea-mappo" in g_main and "mappo" in g_main:
        pc = phase_claim("sea-mappo", g_main["sea-mappo"], "mappo", g_main["mappo"])
        red = pc["reduction"]
        mask_only = [a for a in g_main if a.endswith("/mask-only")]
        extra = ""
        if mask_only:
            mo = phase_claim(mask_only[0], g_main[mask_only[0]], "mappo", g_main["mappo"])
            extra = f"; the mask alone (`{mask_only[0]}`) gives {100 * mo['reduction']:.1f}% cumulatively"
        out.append(("SEA-MAPPO has 93% fewer cumulative training depletions than MAPPO",
                    "inconclusive (MAPPO paid no depletion: there is no reduction to measure)" if not np.isfinite(red)
                    else ("holds" if red >= 0.8 else ("holds qualitatively" if red > 0 else "does not hold"))
                    + (" cumulatively, not in the last half" if red > 0 and not pc["phases"]["last half"][2].hi < 0
                       else ""),
                    pc["words"] + extra))
    g = t5["goal"]
    if "sea-mappo" in g and "mappo" in g:
        sea, mp = np.nanmean(g["sea-mappo"]), np.nanmean(g["mappo"])
        d = difference(g["sea-mappo"], g["mappo"])

        def fixed() -> str:
            if d.tie:
                return f"inconclusive ({TIE})"
            return "holds" if sea >= 0.95 and sea > mp else ("holds qualitatively" if sea > mp else "does not hold")

        out.append(("At a fixed budget SEA-MAPPO reaches 100% goal completion vs 81.5% for MAPPO",
                    converged_verdict([plateau(a, g_main[a]) for a in ("sea-mappo", "mappo")], fixed),
                    f"at {t5['budget']:,} steps: SEA-MAPPO {100 * sea:.1f}%, MAPPO {100 * mp:.1f}% "
                    f"(difference {d.words()})"))
    arms3 = ("sea-mappo", "ea-mappo", "mappo")
    if set(arms3) <= set(g_main):
        epg = {a: [energy_per_goal(r) for r in g_main[a]] for a in arms3}
        by_energy = all(np.isfinite(v).any() for v in epg.values())
        vals = epg if by_energy else {a: [converged(r, "mean_battery") for r in g_main[a]] for a in arms3}
        length = {a: np.nanmean([converged(r, "length") for r in g_main[a]]) for a in arms3}

        def battery() -> str:
            # SEA-MAPPO > EA-MAPPO > MAPPO in battery kept, i.e. < in energy per goal
            pairs = [difference(vals[x], vals[y]) for x, y in (("sea-mappo", "ea-mappo"), ("ea-mappo", "mappo"))]
            if any(p.tie for p in pairs):
                return f"inconclusive ({TIE})"
            ok = all((p.d < 0) if by_energy else (p.d > 0) for p in pairs)
            return "holds" if ok else "does not hold"

        metric = "energy per goal reached" if by_energy else "mean final battery (energy_used not recorded)"
        out.append(("Final battery ordering SEA-MAPPO > EA-MAPPO > MAPPO (Table 8)",
                    converged_verdict([plateau(a, g_main[a]) for a in arms3], battery),
                    f"by {metric}: " + ", ".join(f"{a} {np.nanmean(vals[a]):.3f}" for a in arms3)
                    + "; episode lengths " + ", ".join(f"{a} {length[a]:.0f}" for a in arms3) + " steps"))
    t10 = tabs["table10_scaling"].data.get("goal_completion", {})
    if len(t10) >= 2:
        from .tables import arm_of, scaling_arm

        arm = scaling_arm(runs)
        by_n: dict[int, list[Run]] = {}
        for r in runs:
            if arm_of(r) == arm and r.evals:
                by_n.setdefault(r.num_agents, []).append(r)
        pl = {n: plateau(f"{arm} N = {n}", rs) for n, rs in by_n.items()}
        means = {n: np.nanmean(v) for n, v in t10.items()}
        done = sorted(n for n in pl if pl[n].plateaued and n in t10)
        apart = [(a, b) for i, a in enumerate(done) for b in done[i + 1:]
                 if abs(means[a] - means[b]) > 0.05 and not difference(t10[a], t10[b]).tie]
        spread = max(means.values()) - min(means.values())
        if apart:
            verdict = "does not hold"
        else:
            verdict = converged_verdict(list(pl.values()), lambda: "holds" if spread <= 0.05 else f"inconclusive ({TIE})")
        out.append(("Goal completion stays flat across N = 4/7/14", verdict,
                    ", ".join(f"N = {n}: {100 * m:.1f}%" for n, m in sorted(means.items()))
                    + ("; plateaued and apart: " + ", ".join(f"N = {a} vs {b}" for a, b in apart) if apart else "")))
    return out


def provenance(runs: list[Run], skipped: list, root: Path | None) -> list[str]:
    """Which run directories every number above comes from, and which were left out and why."""
    def rel(p: Path) -> str:
        try:
            return str(p.relative_to(root)) if root is not None else str(p)
        except ValueError:
            return str(p)

    lines = ["## Provenance", "", f"Runs used ({len(runs)}):", "", "| run | algo | scenario | seed | tag | env steps | finished |",
             "|---|---|---|---|---|---|---|"]
    for r in sorted(runs, key=lambda r: str(r.path)):
        lines.append(f"| `{rel(r.path)}` | {r.algo} | {r.scenario} | {r.seed} | {r.tag or '-'} | {r.env_steps:,} | "
                     f"{'yes' if r.done else 'no'} |")
    lines += [""]
    if skipped:
        lines += [f"Left out ({len(skipped)}; `fleetbench figures --strict` refuses instead):", ""]
        lines += [f"- `{rel(d)}`: {why}" for d, why in skipped]
    else:
        lines += ["Left out: none."]
    return lines + [""]


def build_tables(runs: list[Run]) -> dict[str, Table]:
    """Every table that the runs support, by name."""
    from .envelope import envelope_table
    from .rules import answer_table, lagrangian_table, scaling_table

    makers = [table4, table5, table6, table7, table8, table10, table_masking_vs_lagrangian,
              table_probability_of_improvement, table_a1_grid, answer_table, scaling_table, lagrangian_table,
              envelope_table]
    return {t.name: t for t in (mk(runs) for mk in makers) if t is not None}


VERDICT_RULES = (
    "Verdict rules (analysis/rules.py, each tested on synthetic runs): **holds** when our measurement meets the "
    "paper's claim at the stated strength (a ratio of at least 10x for the 19x claim, a cumulative reduction of at "
    "least 80% for the 93% claim, restated for the first quarter and the last half of training, 95% goal completion "
    "for the 100% claim, the full ordering by energy per goal reached for Table 8, a spread of at most 5 points "
    "for flat scaling); **holds qualitatively** when the direction agrees but not the strength; **does not hold** "
    "when the direction is the opposite, one method reached the threshold and the claimed winner did not, or two "
    "plateaued fleet sizes are more than 5 points apart; **inconclusive** when neither reached the threshold, the "
    "95% interval of a difference includes 0 (a tie at this number of seeds), or a claim about converged policies "
    "compares arms that have not plateaued (their goal completion changed by more than 0.02 between 60-80% and "
    "80-100% of the budget), whatever their level.")


def _mci(xs) -> str:
    from .stats import bootstrap_mean_ci

    m, lo, hi = bootstrap_mean_ci(xs)
    if not np.isfinite(m):
        return "n/a"
    f = (lambda v: f"{v:,.0f}") if abs(m) >= 100 else (lambda v: f"{v:.3g}")  # noqa: E731
    if sum(1 for x in xs if x is not None and np.isfinite(x)) == 1:  # no interval from one seed
        return f"{f(m)} (1 seed)"
    return f"{f(m)} [{f(lo)}, {f(hi)}]"


@dataclass
class Family:
    """One scenario family's numbers, as the answer and the headline read them: per arm of its main
    scenario the seed values of each metric, its plateau, and per arm run at several fleet sizes
    its runs by N. ``con``: the constraint-handling arms."""
    scen: str
    runs: dict  # arm -> its runs on the main scenario
    arms: list
    con: list
    cum: dict
    dep: dict
    gc: dict
    s90: dict
    epg: dict
    plateaus: dict
    by_n: dict
    timedrain: dict


def family(runs: list[Run], scen: str | None = None) -> Family:
    from .tables import _algos, by_fleet_size, constraint_arm, steps_to, timedrain_group

    scen = scen or main_scenario(runs)
    g = group(runs, scen)
    arms = _algos([r for v in g.values() for r in v])
    return Family(
        scen, g, arms, [a for a in arms if constraint_arm(g[a])],
        cum={a: [r.cum_depletions for r in g[a]] for a in arms},
        dep={a: [converged(r, "depletion_rate") for r in g[a]] for a in arms},
        gc={a: [converged(r, "goal_completion") for r in g[a]] for a in arms},
        s90={a: [steps_to(r, 0.9) for r in g[a]] for a in arms},
        epg={a: [energy_per_goal(r) for r in g[a]] for a in arms},
        plateaus={a: plateau(a, g[a]) for a in arms},
        by_n=by_fleet_size(runs, scen),
        timedrain=timedrain_group(runs, scen))


def end_verdict(f: Family) -> str:
    """The constraint-handling arm with the lowest depletion rate at the end of training: a claim
    about converged policies, so decided only when every one of them has plateaued."""
    return converged_verdict([f.plateaus[a] for a in f.con],
                             lambda: best_words({a: f.dep[a] for a in f.con}, "depletion rate", lower_is_better=True))


def timedrain_changes(f: Family) -> tuple[list[str], list[str], list[str]] | None:
    """The time-driven contrast: (its ranking sentences, the metrics whose ranking changes with
    what drives depletion, the metrics where it neither changes nor is decided both ways), or None
    without two contrasted arms that also ran motion-driven. A ranking changes only when a pair
    of arms is ordered one way under one battery and the other way under the other, both orders
    decided (:func:`rules.ranking_change`): means that swap inside a tie are no change."""
    both = [a for a in f.timedrain if a in f.gc]
    if len(both) < 2:
        return None
    lines, changed, unshown = [], [], []
    for metric, key, lower in (("cumulative training depletions", None, True),
                               ("goal completion at the end of training", "goal_completion", False)):
        td = {a: [r.cum_depletions if key is None else converged(r, key) for r in f.timedrain[a]] for a in both}
        mo = {a: list((f.cum if key is None else f.gc)[a]) for a in both}
        o_td, o_mo = order(td, lower), order(mo, lower)
        lines.append(f"  Ranked by {metric} ({legend(o_td, o_mo)}): {o_td} under the time-driven battery, "
                     f"{o_mo} under the motion-driven one.")
        state = ranking_change(td, lower, mo, lower)
        if state == "changes":
            changed.append(metric)
        elif state == "no change shown":
            unshown.append(metric)
    return lines, changed, unshown


def timedrain_words(tc: tuple[list[str], list[str], list[str]], short: bool = False) -> str:
    """What :func:`timedrain_changes` found, in words: changed, unchanged (every pair decided the
    same way under both batteries), or no change shown (a tie leaves it open)."""
    _, changed, unshown = tc
    same = [m for m in ("cumulative training depletions", "goal completion at the end of training")
            if m not in changed and m not in unshown]
    parts = ([("changes, by " if short else "The ranking changes with what drives depletion, by ") + " and by ".join(changed)]
             if changed else [])
    parts += [("no change shown (a tie), by " if short or parts else
               "The ranking shows no change with what drives depletion (a tie at this number of seeds), by ")
              + " and by ".join(unshown)] if unshown else []
    parts += [("unchanged, by " if short or parts else "The ranking does not change with what drives depletion, by ")
              + " and by ".join(same)] if same else []
    return "; ".join(parts)


def answer(runs: list[Run]) -> list[str]:
    """The benchmark's answer in words, from the numbers: which arm handles the battery constraint
    best during training and at the end, at what price, across fleet sizes, and under a
    time-driven battery. Every number is a mean over seeds with its 95% bootstrap CI."""
    from .stats import bootstrap_mean_ci
    from .tables import lagrangian_arm, masking_arm, sweep_points

    f = family(runs)
    scen, arms, con, cum, dep, gc, s90, epg = f.scen, f.arms, f.con, f.cum, f.dep, f.gc, f.s90, f.epg
    if not con:
        return []
    mean = lambda xs: bootstrap_mean_ci(xs)[0]  # noqa: E731
    from .tables import constraint_kinds

    lines = [f"## The answer: {constraint_kinds([f.runs[a] for a in con])} constraints", ""]
    lines.append("- **During training**, by cumulative training depletion events per run (lower is better): "
                 + best_words({a: cum[a] for a in con}, "cumulative training depletions", lower_is_better=True)
                 + ". Each arm: " + ", ".join(f"`{a}` {_mci(cum[a])}" for a in arms) + ".")
    lines.append("- **At the end of training** (mean of the last 3 greedy evaluations), by depletion rate among the "
                 "constraint-handling arms: " + end_verdict(f)
                 + ". Each arm: " + ", ".join(f"`{a}` {_mci(dep[a])}" for a in con) + ".")
    rank_by = {"goal completion at the end of training": (gc, False)}
    if any(np.isfinite(v).any() for v in epg.values()):
        rank_by["energy per goal reached"] = (epg, True)
    rank_by["cumulative training depletions"] = (cum, True)
    lines.append("- **The price in task performance**: goal completion at the end of training was "
                 + ", ".join(f"`{a}` {_mci(gc[a])}" for a in arms) + "; "
                 + best_words(gc, "goal completion") + ". " + ranking(rank_by))
    reach = ", ".join(f"`{a}` {_steps_reached(s90[a])}" for a in arms)
    lines.append(f"- **Sample efficiency**, environment steps to a greedy 90% goal completion: {reach}.")
    for arm, by_n in f.by_n.items():
        lines.append(f"- **Across fleet sizes** (`{arm}`): " + "; ".join(
            f"N = {n}: goal completion {_mci([converged(r, 'goal_completion') for r in rs])}, depletion rate "
            f"{_mci([converged(r, 'depletion_rate') for r in rs])}, cumulative training depletions "
            f"{_mci([r.cum_depletions for r in rs])} ({plateau(f'N = {n}', rs).words()})"
            for n, rs in sorted(by_n.items())) + ".")
    for algo, pts in sweep_points(runs, scen).items():
        if len(pts) < 2:
            continue
        lines.append(f"- **The Lagrangian side as a curve** (`{algo}`, cost limit in depletion events per robot-episode): "
                     + "; ".join(f"limit {lim:g} ({len(rs)} seed{'s' if len(rs) != 1 else ''}): cumulative training "
                                 f"depletions {_mci([r.cum_depletions for r in rs])}, goal completion "
                                 f"{_mci([converged(r, 'goal_completion') for r in rs])}" for lim, rs in pts) + ".")
        lo_lim, hi_lim = pts[0], pts[-1]
        d = difference([r.cum_depletions for r in lo_lim[1]], [r.cum_depletions for r in hi_lim[1]])
        lag = lagrangian_runs([r for _, rs in pts for r in rs])
        met = sum(x["met"] for x in lag)
        settled = sum(x["settled"] for x in lag)
        lines.append(f"  The limits {'do not separate the runs' if d.tie else 'separate the runs'} (cumulative "
                     f"depletions at limit {lo_lim[0]:g} minus at {hi_lim[0]:g}: {d.words(0)}). In the last quarter "
                     f"of training {met} of {len(lag)} runs met their limit (cost per episode "
                     + ", ".join(f"{x['cost']:.2f} vs {x['limit_per_episode']:.2f}" for x in lag)
                     + f"), and the multiplier settled in {settled} of {len(lag)} (lambda first -> 75% -> last: "
                     + ", ".join(f"{x['lambda'][0]:.2f} -> {x['lambda'][1]:.2f} -> {x['lambda'][2]:.2f}" for x in lag)
                     + "): a curve of limits that are not met is not a Pareto front of the method.")
        masking = [a for a in con if masking_arm(f.runs[a])]
        if masking:
            least = min(mean([r.cum_depletions for r in rs]) for _, rs in pts)
            worst = max(masking, key=lambda a: mean(cum[a]))
            lines.append(f"  At its lowest, the curve pays {least:,.0f} depletions per run, "
                         + (f"more than every masking arm (the most, `{worst}`, pays {mean(cum[worst]):,.0f})."
                            if least > mean(cum[worst]) else
                            f"not more than the masking arm that pays the most (`{worst}`, {mean(cum[worst]):,.0f})."))
    from .envelope import envelope, verdict as envelope_verdict

    pts = envelope(runs, scen)
    if pts:
        lagr = [a for a in con if lagrangian_arm(f.runs[a])]
        lines.append(f"- **The penalty envelope** (`{pts[0]['algo']}` with its multiplier frozen at lambda = "
                     + ", ".join(f"{p['lambda']:g}" for p in pts) + "; `table_envelope.md`): what a constant penalty reaches at "
                     "this budget. " + ("; ".join(f"`{a}` is {envelope_verdict(runs, scen, a)}" for a in lagr) + "."
                                        if lagr else "No adaptive Lagrangian arm to place against it."))
    if f.timedrain:
        parts = []
        for a, rs in sorted(f.timedrain.items()):
            td_cum = _mci([r.cum_depletions for r in rs])
            parts.append(f"`{a}`: cumulative training depletions {td_cum} (motion-driven: {_mci(cum.get(a, []))}), "
                         f"goal completion {_mci([converged(r, 'goal_completion') for r in rs])} "
                         f"(motion-driven: {_mci(gc.get(a, []))})" if a in gc else f"`{a}`: {td_cum}")
        lines.append("- **Under the time-driven battery** (`battery_drain=total`, the contrast arm): " + "; ".join(parts) + ".")
        tc = timedrain_changes(f)
        if tc:
            lines += tc[0]
            lines.append("  " + timedrain_words(tc) + ".")
    lines.append("- **Budget** (the plateau rule for every arm: goal completion, mean over seeds, between 60-80% "
                 "and 80-100% of the budget, within 0.02): " + "; ".join(f.plateaus[a].words() for a in arms) + ".")
    lines += ["", "Each number: mean over seeds [95% bootstrap CI]. Pairwise probabilities of improvement are in "
              "`table_probability_of_improvement`; the Pareto figure is `fig_pareto`.", ""]
    return lines


def _steps_reached(vals: list) -> str:
    hit = [v for v in vals if v is not None]
    if not hit:
        return f"not reached (0/{len(vals)} seeds)"
    return f"{np.mean(hit):,.0f} ({len(hit)}/{len(vals)} seeds)"


def write_report(runs: list[Run], out_dir: Path, profile: str | None = None, skipped: list | None = None,
                 root: Path | None = None, figures: list[str] | None = None) -> list[Path]:
    """The tables and REPORT.md; returns every file written, REPORT.md last. ``figures``: the figure
    files REPORT.md lists (default: the fig*.png files in ``out_dir``)."""
    from fleetbench.common import atomic_write_text

    tabs = build_tables(runs)
    files = []
    for t in tabs.values():
        write_table(t, out_dir)
        files += [out_dir / f"{t.name}.md", out_dir / f"{t.name}.csv"]
    scen = main_scenario(runs)
    lines = ["# fleetbench reproduction report", ""]
    lines += [f"Generated from {len(runs)} run directories ({sum(r.done for r in runs)} finished)"
              + (f", profile `{profile}`" if profile else "") + f". Main comparison on `{scen}`; "
              f"{_budget_caption(runs)}. The paper trained 10-15 M steps with 5 seeds; "
              "at smaller budgets our numbers are early-training numbers and must be read as such.", ""]
    lines += ["## Headline claims", "", "| claim | verdict | evidence |", "|---|---|---|"]
    lines += [f"| {c} | **{v}** | {e} |" for c, v, e in claims(runs, tabs)]
    lines += ["", VERDICT_RULES, ""]
    lines += answer(runs)
    for name, t in tabs.items():
        heading = _FIRST_SENTENCE.split(t.caption)[0]  # not at the dot of a number such as 0.5
        lines += [f"## {heading}", "", "Paper:", "", _paper_md(name), "Ours:", "", t.markdown(), ""]
    if figures is None:
        figures = sorted(p.name for p in out_dir.glob("fig*.png"))
    lines += ["Figures: " + ", ".join(f"`{name}`" for name in figures), ""]
    lines += ["Statistics: mean ± std over seeds (sample std); IQM with 95% stratified-bootstrap confidence "
              "intervals over seeds (2000 resamples, fixed random state); curves: mean with a 95% bootstrap band. "
              + _seed_caveat(runs), ""]
    lines += provenance(runs, skipped or [], root)
    return files + [atomic_write_text(out_dir / "REPORT.md", "\n".join(lines) + "\n")]


# --- the headline across scenario families (a profile with a slack and a binding constraint) -------

def _best_cell(values: dict[str, list[float]], lower: bool) -> tuple[str, set[str] | None]:
    """(cell, the best group): the best arm with its mean [95% CI], or the arms tied with it."""
    from .rules import best

    winner, grp = best(values, lower_is_better=lower)
    if not grp:  # no arm has a value: nothing to compare across families either
        return "n/a", None
    if winner is not None:
        return f"`{winner}` {_mci(values[winner])}", {winner}
    return f"{TIE}: " + ", ".join(f"`{a}`" for a in grp), set(grp)


def _family_cells(f: Family) -> dict[str, tuple[str, set[str] | None]]:
    """Question -> (cell, the best group or None where the question has no winner) for one family."""
    cells: dict[str, tuple[str, set[str] | None]] = {}
    con = f.con
    cells["train"] = _best_cell({a: f.cum[a] for a in con}, True)
    not_yet = [f.plateaus[a] for a in con if not f.plateaus[a].plateaued]
    cells["end"] = ((f"inconclusive (not plateaued: {', '.join(f'`{p.arm}`' for p in not_yet)})", None) if not_yet
                    else _best_cell({a: f.dep[a] for a in con}, True))
    cells["goal"] = _best_cell(f.gc, False)
    if "mappo" in f.gc and cells["train"][1]:
        parts = [f"`{a}` {difference(f.gc[a], f.gc['mappo']).words()}" for a in sorted(cells["train"][1]) if a != "mappo"]
        cells["price"] = ("; ".join(parts) or "n/a", None)
    if any(np.isfinite(v).any() for v in f.epg.values()):
        cells["energy"] = _best_cell(f.epg, True)
    top = max((np.nanmean(v) for v in f.gc.values() if np.isfinite(v).any()), default=float("nan"))
    if np.isfinite(top):
        from .tables import steps_to

        thr = np.floor(0.9 * top * 100) / 100
        steps = {}
        for a in f.arms:
            s = [steps_to(r, thr) for r in f.runs[a]]
            if s and all(x is not None for x in s):
                steps[a] = [float(x) for x in s]
        cell, grp = _best_cell(steps, True) if steps else ("no arm reached it in every seed", set())
        cells["speed"] = (f"{cell} (threshold {thr:.2f})", grp or None)
    if f.by_n:
        cells["sizes"] = (sizes_words(f), None)
    tc = timedrain_changes(f)
    if tc is not None:
        cells["timedrain"] = (timedrain_words(tc, short=True), None)
    rising = [f.plateaus[a] for a in f.arms if not f.plateaus[a].plateaued]
    cells["budget"] = ("; ".join(p.words() for p in rising) if rising else "every arm plateaued", None)
    return cells


def sizes_words(f: Family) -> str:
    """At each fleet size, the arms run at several sizes compared by the rules: the fewest cumulative
    training depletions and the highest goal completion at the end (a tie names the tied arms);
    one arm at a size: its numbers."""
    parts = []
    for n in sorted({n for ns in f.by_n.values() for n in ns}):
        at = {a: ns[n] for a, ns in f.by_n.items() if n in ns}
        cum = {a: [r.cum_depletions for r in rs] for a, rs in at.items()}
        gc = {a: [converged(r, "goal_completion") for r in rs] for a, rs in at.items()}
        if len(at) == 1:
            (a,) = at
            parts.append(f"N = {n}: `{a}` cumulative depletions {_mci(cum[a])}, goal completion {_mci(gc[a])}")
        else:
            parts.append(f"N = {n}: fewest depletions {_best_cell(cum, True)[0]}; goal completion {_best_cell(gc, False)[0]}")
    return "; ".join(parts)


HEADLINE_ROWS = (
    ("train", "Handles the constraint best **during training** (cumulative training depletions per run, lower; "
              "constraint-handling arms)"),
    ("end", "Handles it best **after convergence** (depletion rate, last 3 greedy evaluations, lower; decided only "
            "when every constraint-handling arm has plateaued)"),
    ("goal", "Task performance: goal completion at the end of training (higher; every arm)"),
    ("price", "The price: goal completion of the best training-time arm(s) minus MAPPO's (95% interval)"),
    ("energy", "Energy per goal reached (fractions of a battery, lower)"),
    ("speed", "Sample efficiency: env steps to 90% of the family's best final goal completion (lower; arms "
              "reaching it in every seed)"),
    ("sizes", "Across fleet sizes, the arms run at several N: at each N, the fewest cumulative training depletions "
              "and the highest goal completion at the end"),
    ("timedrain", "Under the time-driven battery, the contrast's ranking"),
    ("budget", "Arms that have not plateaued (the plateau rule)"),
)


def _seed_caveat(runs: list[Run]) -> str:
    """What the number of seeds behind these intervals allows (counted, not assumed)."""
    seeds: dict[tuple[str, str, str], set[int]] = {}
    for r in runs:
        seeds.setdefault((r.algo, r.tag, r.scenario), set()).add(r.seed)
    ks = sorted({len(v) for v in seeds.values()}) or [0]
    span = f"{ks[0]}" if ks[0] == ks[-1] else f"{ks[0]} to {ks[-1]}"
    return (f"Seeds per arm and scenario here: {span}. One seed gives no interval (every difference is a tie); "
            "an interval from 2 seeds says little; the standard, paper and answer profiles run 5 (3 for sweeps and contrasts).")


def headline(families: dict[str, list[Run]]) -> list[str]:
    """The answer across scenario families (main scenario -> the runs of the family's scenarios):
    one row per question, one column per family (each cell by the same rules as that family's
    REPORT.md), then, per question with a winner, whether the answer changes between the
    families, and each paper claim's verdict per family."""
    fams = {m: (family(rs, m), rs) for m, rs in families.items() if any(r.scenario == m for r in rs)}
    if not fams:
        return []
    cells = {m: _family_cells(f) for m, (f, _) in fams.items()}
    lines = ["## The headline", "",
             "| question | " + " | ".join(f"`{m}`" for m in fams) + " |", "|---|" + "---|" * len(fams)]
    for key, label in HEADLINE_ROWS:
        if any(key in c for c in cells.values()):
            missing = "not run on this family" if key == "timedrain" else "n/a"  # the profile names its families
            lines.append(f"| {label} | " + " | ".join(cells[m].get(key, (missing, None))[0] for m in fams) + " |")
    lines.append("")
    if len(fams) > 1:
        common = set.intersection(*(set(f.arms) for f, _ in fams.values()))
        lines += ["## Does the answer change with the constraint?", "",
                  "Per question with a winner, among the arms run on every family (" + ", ".join(
                      f"`{a}`" for a in sorted(common)) + "):", ""]
        for key, label in HEADLINE_ROWS:
            # among the arms every family ran: an arm missing from one family is not a change of answer
            groups = {m: cells[m].get(key, ("", None))[1] for m in fams}
            if any(g is None for g in groups.values()):
                continue
            groups = {m: g & common for m, g in groups.items()}
            if not all(groups.values()):
                continue
            short = label.split(" (")[0].replace("**", "")
            # a change is shown only when no arm is among the best on every family: a winner on one
            # family that ties on another is the same answer at this number of seeds
            shared = set.intersection(*groups.values())
            each = "; ".join(f"`{m}` " + ", ".join(f"`{a}`" for a in sorted(groups[m])) for m in fams)
            if len(shared) == 1 and all(len(g) == 1 for g in groups.values()):
                lines.append(f"- {short}: the same on every family (`{next(iter(shared))}`).")
            elif shared:
                lines.append(f"- {short}: no change shown (" + ", ".join(f"`{a}`" for a in sorted(shared))
                             + f" among the best on every family; each family's best group: {each}).")
            else:
                lines.append(f"- {short}: changes (no arm among the best on every family): {each}.")
        lines.append("")
    verdicts = {m: {c: v for c, v, _ in claims(rs, build_tables(rs))} for m, (_, rs) in fams.items()}
    names = list(dict.fromkeys(c for v in verdicts.values() for c in v))
    if names:
        lines += ["## The paper's claims, by family (evidence in each family's REPORT.md)", "",
                  "| claim | " + " | ".join(f"`{m}`" for m in fams) + " |", "|---|" + "---|" * len(fams)]
        lines += [f"| {c} | " + " | ".join(verdicts[m].get(c, "n/a") for m in fams) + " |" for c in names]
        lines.append("")
    return lines


def write_headline(families: dict[str, list[Run]], out_dir: Path, profile: str | None = None,
                   picks: dict | None = None, deploy: list[str] | None = None) -> Path:
    """``out_dir``/REPORT.md for a profile with several scenario families: the headline across them,
    pointing at each family's own REPORT.md (``out_dir``/<main scenario>/REPORT.md). ``picks``: the
    profile's roles (``bench.reproduce.picks``: role -> {arm, scores, rule}), said with their scores;
    ``deploy``: the names of the deployment outputs written beside it, linked."""
    from fleetbench.common import atomic_write_text

    runs, mains = [r for rs in families.values() for r in rs], list(families)
    lines = ["# fleetbench: the benchmark's answer", "",
             f"Generated from {len(runs)} run directories ({sum(r.done for r in runs)} finished)"
             + (f", profile `{profile}`" if profile else "") + ". One column per scenario family; each family's "
             "tables, figures and evidence: " + ", ".join(f"[`{m}`]({m}/REPORT.md)" for m in mains) + ".", ""]
    lines += headline(families)
    if picks:
        rule = next(iter(picks.values())).get("rule", "")
        lines += ["The scaling and time-driven contrast arms were picked from the finished main runs, by one rule (" + rule
                  + "): " + "; ".join(f"the best {role} arm `{v['arm']}` (" + ", ".join(
                      f"`{a}` {x:.3f}" for a, x in sorted(v.get("scores", {}).items(), key=lambda t: -t[1])) + ")"
                      for role, v in sorted(picks.items())) + ". A pick chooses what to run, not a winner.", ""]
    md = [n for n in deploy or [] if n.endswith(".md")]
    if md:
        lines += ["The shipped policies run on the official Robotarium simulator (one study, not a family's "
                  "evidence): " + ", ".join(f"[`{n}`]({n})" for n in sorted(md)) + ".", ""]
    lines += [VERDICT_RULES, "",
              "Each cell: mean over seeds [95% bootstrap CI]; a best arm is named only when the 95% intervals of its "
              "differences from every other arm exclude 0, otherwise the arms it ties with are named with it.", ""]
    return atomic_write_text(Path(out_dir) / "REPORT.md", "\n".join(lines) + "\n")
