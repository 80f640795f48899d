"""The report's rules: every verdict and ranking sentence of REPORT.md's "by the rules" section
comes from one of these functions, and each has a test on synthetic runs (tests/test_rules.py,
one per defect that a review of the v1 report found; issue 26).

- **Plateau** (:func:`plateau`): an arm has plateaued when its greedy goal completion, mean over
  seeds, changed by at most ``PLATEAU_TOLERANCE`` between 60-80% and 80-100% of the budget. It
  is applied to every arm, not only the best one. Its words carry the 95% interval of the seeds'
  own changes, which is not part of the rule (the rule reads the mean): it says how firmly a
  "still rising" or a "plateaued" stands.
- **Differences** (:func:`difference`): a difference between two arms is claimed only when the
  95% bootstrap interval of the difference of their seed means excludes 0; otherwise it is a
  "tie at this number of seeds". A "best" arm (:func:`best`) is named only when it beats every
  other arm by that rule; otherwise the arms it ties with are named with it.
- **Converged verdicts** (:func:`converged_verdict`): a claim about converged policies is decided
  when the policies compared have plateaued, whatever their level, and is "inconclusive (not
  plateaued: ...)" otherwise, naming the arms. The fixed-budget claim follows the same rule.
- **Rankings** (:func:`ranking`) name the metric they rank by, write a tie as ``≈`` (as letters
  where ties are not transitive, :func:`order`), and say when
  another metric ranks the arms differently: when it reverses a pair whose order both metrics
  decide (:func:`reversed_pairs`; means that swap inside a tie are no change).
- **Depletions by phase** (:func:`phase_claim`): a claim about training depletions is judged on
  the cumulative count and restated for the first quarter and the last half of training.
- **Energy** (:func:`energy_per_goal`): battery use is compared per goal reached, not by the
  battery at the end of episodes of different lengths.
- **The Lagrangian side** (:func:`lagrangian_runs`): each run's cost in its last quarter
  against its limit, whether its multiplier settled, and whether the limits separate the runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .runs import Run
from .stats import RANDOM_STATE, bootstrap_mean_ci
from .tables import converged, phase_mean

__all__ = ["PLATEAU_TOLERANCE", "TIE", "Plateau", "plateau", "Diff", "difference", "best", "converged_verdict",
           "order", "legend", "reversed_pairs", "ranking_change", "ranking", "phase_claim", "energy_per_goal", "lagrangian_runs", "lagrangian_table", "answer_table", "scaling_table", "LAMBDA_SETTLED"]

PLATEAU_TOLERANCE = 0.02
TIE = "tie at this number of seeds"
#: A multiplier has settled when it moved by at most this share of its value over the last quarter.
LAMBDA_SETTLED = 0.05


# --- plateau --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Plateau:
    arm: str
    early: float  # mean greedy goal completion over 60-80% of the budget (mean over seeds)
    late: float  # over 80-100%
    plateaued: bool | None  # None: too few evaluations in a window to tell
    # 95% bootstrap interval of the seeds' own changes (late - early, paired by seed): shown, not
    # used by the rule, so a reader sees how firmly "still rising" or "plateaued" stands
    lo: float = float("nan")
    hi: float = float("nan")

    @property
    def gain(self) -> float:
        return self.late - self.early

    def words(self) -> str:
        if self.plateaued is None:
            return f"`{self.arm}`: too few evaluations to tell"
        state = "plateaued" if self.plateaued else ("still rising" if self.gain > 0 else "still falling")
        # a number that rounds to the tolerance gets a fourth digit: "+0.020, still rising" misreads
        g = 4 if f"{abs(self.gain):.3f}" == f"{PLATEAU_TOLERANCE:.3f}" else 3
        ci = ""
        if np.isfinite(self.lo) and np.isfinite(self.hi):
            d = 4 if any(f"{abs(v):.3f}" == f"{PLATEAU_TOLERANCE:.3f}" for v in (self.lo, self.hi)) else 3
            ci = f" [{self.lo:+.{d}f}, {self.hi:+.{d}f}]"
        return f"`{self.arm}` {state} ({self.early:.3f} -> {self.late:.3f}, {self.gain:+.{g}f}{ci})"


def plateau(arm: str, runs: list[Run], key: str = "goal_completion") -> Plateau:
    """The plateau rule for one arm, over its seeds (on the mean change; the interval of the
    seeds' changes comes with it for the reader, :class:`Plateau`)."""
    budget = max((r.env_steps for r in runs), default=0)

    def window(rs: list[Run], lo: float, hi: float) -> float:
        vals = [e[key] for r in rs for e in r.evals
                if lo * budget < e["env_steps"] <= hi * budget and e.get(key) is not None]
        return float(np.mean(vals)) if vals else float("nan")

    early, late = window(runs, 0.6, 0.8), window(runs, 0.8, 1.0)
    ok = bool(np.isfinite(early) and np.isfinite(late))
    gains = [window([r], 0.8, 1.0) - window([r], 0.6, 0.8) for r in runs]  # [seeds]; nan: a window empty
    _, lo, hi = bootstrap_mean_ci(gains) if sum(np.isfinite(gains)) >= 2 else (0.0, float("nan"), float("nan"))
    return Plateau(arm, early, late, abs(late - early) <= PLATEAU_TOLERANCE if ok else None, lo, hi)


# --- differences ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Diff:
    d: float  # mean(a) - mean(b)
    lo: float
    hi: float

    @property
    def tie(self) -> bool:
        return not (self.lo > 0 or self.hi < 0)

    def words(self, digits: int = 3) -> str:
        if not np.isfinite(self.d):
            return f"{TIE} (no value on one side)"
        if not (np.isfinite(self.lo) and np.isfinite(self.hi)):  # one seed: no interval to read
            return f"{TIE} ({self.d:+.{digits}f}, no interval from one seed)"
        ci = f"{self.d:+.{digits}f} [{self.lo:+.{digits}f}, {self.hi:+.{digits}f}]"
        return f"{TIE} ({ci})" if self.tie else ci


def difference(a: list[float], b: list[float], reps: int = 2000) -> Diff:
    """The difference of seed means with a 95% bootstrap interval (each arm's seeds resampled
    independently, a fixed random state). One seed on either side: the interval is unknown, so
    it is a tie."""
    x = np.asarray([v for v in a if v is not None and np.isfinite(v)], dtype=float)
    y = np.asarray([v for v in b if v is not None and np.isfinite(v)], dtype=float)
    if x.size == 0 or y.size == 0:
        return Diff(float("nan"), float("-inf"), float("inf"))
    d = float(x.mean() - y.mean())
    if x.size < 2 or y.size < 2:
        return Diff(d, float("-inf"), float("inf"))
    rng = np.random.default_rng(RANDOM_STATE)
    boots = x[rng.integers(0, x.size, (reps, x.size))].mean(axis=1) - y[rng.integers(0, y.size, (reps, y.size))].mean(axis=1)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return Diff(d, float(lo), float(hi))


def best(values: dict[str, list[float]], lower_is_better: bool = False) -> tuple[str | None, list[str]]:
    """(winner, tied): the arm with the best seed mean, and the arms that tie with it by
    :func:`difference`. ``winner`` is None when any arm ties with it: then no single arm is best."""
    arms = [a for a in values if any(np.isfinite(v) for v in values[a])]
    if not arms:
        return None, []
    sign = -1.0 if lower_is_better else 1.0
    top = max(arms, key=lambda a: sign * np.nanmean(values[a]))
    tied = [a for a in arms if a != top and difference(values[top], values[a]).tie]
    return (None if tied else top), [top] + tied


def best_words(values: dict[str, list[float]], metric: str, lower_is_better: bool = False) -> str:
    winner, group = best(values, lower_is_better)
    if not group:
        return f"no arm has a value of {metric}"
    if winner is not None:
        return f"`{winner}` has the {'lowest' if lower_is_better else 'highest'} {metric}, apart from every other arm"
    return (f"{', '.join(f'`{a}`' for a in group)}: a {TIE} for the {'lowest' if lower_is_better else 'highest'} "
            f"{metric} (95% intervals of their differences include 0)")


# --- verdicts about converged policies ------------------------------------------------------------

def converged_verdict(plateaus: list[Plateau], decide) -> str:
    """``decide()`` when every compared arm has plateaued (whatever its level), else inconclusive."""
    not_yet = [p for p in plateaus if not p.plateaued]
    if not_yet:
        return "inconclusive (not plateaued: " + "; ".join(p.words() for p in not_yet) + ")"
    return decide()


# --- rankings -------------------------------------------------------------------------------------

def order(vals: dict[str, list[float]], lower: bool) -> str:
    """The arms best first by seed mean. Where the ties are transitive (each run of neighbours
    joined by a tie ties pairwise, every other pair decided) a chain: ``>`` where the difference
    excludes a tie, ``≈`` where it is a tie at this number of seeds. Otherwise the chain would
    misread (``a ≈ b ≈ c`` with ``a`` decidedly better than ``c``), so each arm gets letters, one
    per maximal group of arms that tie pairwise (a compact letter display): two arms share a
    letter exactly when they tie."""
    arms = sorted((a for a in vals if any(np.isfinite(v) for v in vals[a])),
                  key=lambda a: np.nanmean(vals[a]) * (1 if lower else -1))
    tie = {(a, b): difference(vals[a], vals[b]).tie for i, a in enumerate(arms) for b in arms[i + 1:]}
    tied = lambda a, b: a == b or tie.get((a, b), tie.get((b, a), False))  # noqa: E731
    groups = _tie_cliques(arms, tied)
    runs = []
    for a in arms:  # the chain's runs: neighbours joined by a tie
        if runs and tied(runs[-1][-1], a):
            runs[-1].append(a)
        else:
            runs.append([a])
    if sorted(map(sorted, groups)) == sorted(map(sorted, runs)):  # the chain says exactly the ties
        return " > ".join(" ≈ ".join(f"`{a}`" for a in r) for r in runs)
    letters = {a: "" for a in arms}
    for k, g in enumerate(sorted(groups, key=lambda g: sorted(arms.index(a) for a in g))):
        for a in g:
            letters[a] += "abcdefghijklmnopqrstuvwxyz"[k]
    return ", ".join(f"`{a}` ({letters[a]})" for a in arms)


def legend(*orders: str) -> str:
    """What the ties in these :func:`order` texts are written as (a chain's ``≈``, letters, both)."""
    letters = ["` (" in o for o in orders]
    how = "a shared letter" if all(letters) else ("≈ or a shared letter" if any(letters) else "≈")
    return f"{how}: {TIE}"


def _tie_cliques(arms: list[str], tied) -> list[set[str]]:
    """The maximal sets of arms that tie pairwise (Bron-Kerbosch; a handful of arms)."""
    out: list[set[str]] = []

    def grow(r: set, p: set, x: set) -> None:
        if not p and not x:
            out.append(r)
        for a in [a for a in arms if a in p]:
            nb = {b for b in arms if b != a and tied(a, b)}
            grow(r | {a}, p & nb, x & nb)
            p, x = p - {a}, x | {a}

    grow(set(), set(arms), set())
    return out


def _pair_signs(vals: dict[str, list[float]], lower: bool, arms: list[str]) -> dict[tuple[str, str], int]:
    """Per pair (a, b): +1 when a is better than b, -1 when worse, 0 for a tie (:func:`difference`)."""
    out = {}
    for i, a in enumerate(arms):
        for b in arms[i + 1:]:
            d = difference(vals[a], vals[b])
            out[(a, b)] = 0 if d.tie else (1 if (d.d < 0) == lower else -1)
    return out


def _signs_both(x, x_lower, y, y_lower):
    arms = sorted(set(x) & set(y))
    return _pair_signs(x, x_lower, arms), _pair_signs(y, y_lower, arms)


def reversed_pairs(x: dict[str, list[float]], x_lower: bool, y: dict[str, list[float]], y_lower: bool) -> list[tuple[str, str]]:
    """The pairs of arms that one set of values orders one way and the other the opposite way,
    each order decided (its difference's interval excludes 0): a change of ranking. Means that
    merely swap inside a tie are not one."""
    sx, sy = _signs_both(x, x_lower, y, y_lower)
    return [p for p in sx if sx[p] * sy[p] < 0]


def ranking_change(x: dict[str, list[float]], x_lower: bool, y: dict[str, list[float]], y_lower: bool) -> str:
    """"changes" (a decided pair reversed, :func:`reversed_pairs`), "unchanged" (every pair decided
    the same way by both) or "no change shown" (no reversal, but a tie on either side leaves it open)."""
    sx, sy = _signs_both(x, x_lower, y, y_lower)
    if any(sx[p] * sy[p] < 0 for p in sx):
        return "changes"
    return "no change shown" if any(sx[p] == 0 or sy[p] == 0 for p in sx) else "unchanged"


def ranking(values_by_metric: dict[str, tuple[dict[str, list[float]], bool]]) -> str:
    """One sentence per ranking: the first metric's order (best first, ">" = "better than", "≈" = a
    tie), named, then every other metric: its order where it reverses a decided pair of the first
    (:func:`reversed_pairs`), else that it ranks them the same or reverses no pair beyond a tie.
    ``values_by_metric``: metric -> (arm -> seed values, lower_is_better)."""
    items = list(values_by_metric.items())
    (m0, (v0, l0)), rest = items[0], items[1:]
    first = order(v0, l0)
    tail, shown = "", [first]
    for m, (v, lower) in rest:
        common = {a: v[a] for a in v if a in v0}
        o = order(common, lower)
        if reversed_pairs(v0, l0, v, lower):
            tail += f" Ranked by {m} instead ({'lower' if lower else 'higher'} is better): {o}."
            shown.append(o)
        elif o == order({a: v0[a] for a in common}, l0):
            tail += f" {m[0].upper() + m[1:]} ranks them the same."
        else:
            tail += f" {m[0].upper() + m[1:]} reverses no pair beyond a tie ({o})."
            shown.append(o)
    return f"Ranked by {m0} ({'lower' if l0 else 'higher'} is better; {legend(*shown)}): {first}.{tail}"


# --- depletions by phase --------------------------------------------------------------------------

def phase_claim(a: str, runs_a: list[Run], b: str, runs_b: list[Run]) -> dict:
    """``a`` against ``b`` on training depletions: the cumulative reduction (1 - a / b, of the seed
    means) and, per phase (first quarter, last half), the difference of depletions per
    robot-episode with its interval. The words say in which phases ``a`` pays fewer."""
    ca, cb = [r.cum_depletions for r in runs_a], [r.cum_depletions for r in runs_b]
    red = 1.0 - np.mean(ca) / np.mean(cb) if np.mean(cb) > 0 else float("nan")
    phases = {}
    for name, lo, hi in (("first quarter", 0.0, 0.25), ("last half", 0.5, 1.0)):
        da = [phase_mean(r, "train_depletion_rate", lo, hi) for r in runs_a]
        db = [phase_mean(r, "train_depletion_rate", lo, hi) for r in runs_b]
        phases[name] = (_nanmean(da), _nanmean(db), difference(da, db))
    parts = []
    for name, (ma, mb, d) in phases.items():
        how = "" if d.tie else ("fewer; " if d.hi < 0 else "more; ")  # a tie's words say so
        parts.append(f"{name}: `{a}` {ma:.4f} vs `{b}` {mb:.4f} per robot-episode ({how}{d.words(4)})")
    words = (f"cumulative training depletions {np.mean(ca):,.0f} vs {np.mean(cb):,.0f} "
             f"(reduction {100 * red:.1f}%); by phase, " + "; ".join(parts))
    return {"reduction": red, "phases": phases, "words": words}


def _nanmean(xs) -> float:
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(xs)) if xs else float("nan")


# --- energy -----------------------------------------------------------------------------------------

def energy_per_goal(run: Run, last: int = 3) -> float:
    """Battery used per goal reached (fractions of a battery per robot parked), over the last
    ``last`` greedy evaluations: ``energy_used / goal_completion`` of their means. NaN for runs
    from before ``energy_used`` was recorded, or with no goal reached."""
    used, gc = converged(run, "energy_used", last), converged(run, "goal_completion", last)
    return used / gc if np.isfinite(used) and gc > 0 else float("nan")


# --- the Lagrangian side ----------------------------------------------------------------------------

def lagrangian_runs(runs: list[Run]) -> list[dict]:
    """Per run of a Lagrangian arm: its cost limit, the mean training cost per episode over the last
    quarter of its updates (the constraint's unit: depletion events per episode, against
    ``cost_limit`` per robot-episode x N), whether that met the limit, the multiplier's trajectory
    (first, at 75%, last) and whether it settled (moved by at most LAMBDA_SETTLED of its value
    over the last quarter)."""
    out = []
    for r in runs:
        lim = r.config.get("algo_config", {}).get("cost_limit")
        lam = [u.get("lambda") for u in r.updates if u.get("lambda") is not None]
        if r.traits["constraint"] != "lagrangian" or lim is None or not lam:
            continue
        q = r.updates[int(0.75 * len(r.updates)):]
        cost = [u.get("train_cost") for u in q if u.get("train_cost") is not None]
        mean_cost = float(np.mean(cost)) if cost else float("nan")
        budget = float(lim) * r.num_agents
        l75 = lam[int(0.75 * (len(lam) - 1))]
        settled = abs(lam[-1] - l75) <= LAMBDA_SETTLED * max(abs(lam[-1]), 1e-6)
        out.append({"run": r, "limit": float(lim), "limit_per_episode": budget, "cost": mean_cost,
                    "met": bool(np.isfinite(mean_cost) and mean_cost <= budget), "lambda": (lam[0], l75, lam[-1]),
                    "settled": bool(settled)})
    return out


# --- the answer's metrics, one table ------------------------------------------------------------------

def _cell(xs, digits=3) -> str:
    from .stats import bootstrap_mean_ci

    xs = [x for x in xs if x is not None and np.isfinite(x)]
    if not xs:
        return "n/a"
    if len(xs) == 1:
        return f"{xs[0]:.{digits}f} (1 seed)"
    m, lo, hi = bootstrap_mean_ci(xs)
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


_ANSWER_COLS = ["seeds", "goal completion (end)", "depletions / robot-episode, first quarter",
                "depletions / robot-episode, last half", "cumulative depletions", "energy per goal reached",
                "interventions / robot-episode (end)", "mask restricted / robot-episode (end)",
                "steps to 90% (reached/seeds)", "plateau"]


def _answer_row(a: str, rs: list[Run]) -> tuple[dict, list[str]]:
    """One arm's (or one arm at one fleet size's) answer metrics: (seed values, the row's cells)."""
    from .tables import steps_to

    n = rs[0].num_agents
    s90 = [steps_to(r, 0.9) for r in rs]
    hit = [s for s in s90 if s is not None]
    d = {"goal": [converged(r, "goal_completion") for r in rs],
         "first_quarter": [phase_mean(r, "train_depletion_rate", 0.0, 0.25) for r in rs],
         "last_half": [phase_mean(r, "train_depletion_rate", 0.5, 1.0) for r in rs],
         "whole_run": [phase_mean(r, "train_depletion_rate", 0.0, 1.0) for r in rs],
         "cum": [r.cum_depletions for r in rs], "energy_per_goal": [energy_per_goal(r) for r in rs],
         "interventions": [converged(r, "mask_interventions") / n for r in rs],
         "restricted": [converged(r, "mask_restricted") / n for r in rs], "steps90": s90,
         "plateau": plateau(a, rs)}
    return d, [str(len(rs)), _cell(d["goal"]), _cell(d["first_quarter"], 4), _cell(d["last_half"], 4),
               _cell(d["cum"], 0), _cell(d["energy_per_goal"]), _cell(d["interventions"], 2), _cell(d["restricted"], 2),
               (f"{np.mean(hit):,.0f} ({len(hit)}/{len(s90)})" if hit else f"not reached (0/{len(s90)})"),
               d["plateau"].words().split("` ", 1)[-1]]


_ANSWER_NOTES = ("Goal completion: the last 3 greedy evaluations. Depletions: the training rollouts, by phase of "
                 "training (share of updates). Energy per goal reached: battery used per robot over goal completion "
                 "(fractions of a battery; n/a for runs from before energy_used was recorded). Interventions: moves "
                 "the battery mask turned into null (the replacement arms'), per robot-episode, at the end; mask "
                 "restricted: the steps at which the battery mask removed a move from an acting robot's choice (the "
                 "masking arms' counterpart; n/a for runs from before it was recorded). Plateau: goal completion "
                 "between 60-80% and 80-100% of the budget")


def answer_table(runs: list[Run]):
    """Per arm of the main comparison: the metrics the answer is read from (issue 26), each cell a
    mean over seeds with its 95% bootstrap interval: goal completion at the end (environment v2),
    training depletions per robot-episode in the first quarter and the last half, cumulative
    depletions, energy per goal reached, safety-layer interventions per robot-episode, steps to a
    greedy 90% goal completion, and the plateau rule's state."""
    from .tables import Table, _algos, _seeds, group, main_scenario

    scen = main_scenario(runs)
    g = group(runs, scen)
    arms = _algos([r for v in g.values() for r in v])
    rows, data = [], {}
    for a in arms:
        data[a], cells = _answer_row(a, g[a])
        rows.append([a] + cells)
    cap = (f"The answer's metrics ({scen}, {_seeds(g)}; mean over seeds [95% bootstrap CI]). " + _ANSWER_NOTES)
    return Table("table_answer_metrics", cap, ["arm"] + _ANSWER_COLS, rows, data)


def scaling_table(runs: list[Run]):
    """The same metrics per fleet size for every main arm run at several sizes of the main
    scenario's family (the scaling arms), or None without one: the study across N = 4/7/14 reads
    from here, whichever arms it scaled (not only SEA-MAPPO, as Table 10)."""
    from .tables import Table, _algos, by_fleet_size, main_scenario

    scen = main_scenario(runs)
    fam = scen.rsplit("-n", 1)[0]
    by = by_fleet_size(runs, scen)
    if not by:
        return None
    rows, data = [], {}
    for a in _algos([r for ns in by.values() for rs in ns.values() for r in rs]):
        for n, rs in sorted(by[a].items()):
            data[(a, n)], cells = _answer_row(f"{a} N = {n}", rs)
            rows.append([a, str(n)] + cells)
    cap = (f"The arms run at several fleet sizes (not in the paper; the {fam} family; mean over seeds [95% bootstrap "
           f"CI]; at each N its own scenario, {fam}-n<N>). " + _ANSWER_NOTES)
    return Table("table_scaling_arms", cap, ["arm", "N"] + _ANSWER_COLS, rows, data)


def lagrangian_table(runs: list[Run]):
    """Every Lagrangian run of the main scenario (its default limit, the sweep's, the time-driven
    contrast's): the cost it
    reached in the last quarter of training against its limit, whether it met it, and its
    multiplier's trajectory (first, at 75%, last) and whether it settled; None without such runs."""
    from .tables import Table, main_scenario

    scen = main_scenario(runs)
    lag = lagrangian_runs([r for r in runs if r.scenario == scen and r.evals])
    if not lag:
        return None
    lag.sort(key=lambda x: (x["run"].algo, x["run"].tag.startswith("timedrain"), x["limit"], x["run"].seed))
    cols = ["algorithm", "variant", "seed", "cost limit (per robot-episode)", "limit per episode (x N)",
            "training cost per episode, last quarter", "met", "lambda: first -> 75% -> last", "settled"]
    rows = [[x["run"].algo, x["run"].tag or "-", str(x["run"].seed), f"{x['limit']:g}", f"{x['limit_per_episode']:.2f}",
             f"{x['cost']:.3f}", "yes" if x["met"] else "no",
             " -> ".join(f"{v:.3f}" for v in x["lambda"]), "yes" if x["settled"] else "no"] for x in lag]
    cap = (f"The Lagrangian runs ({scen}): the depletion cost each reached against its limit and its multiplier "
           f"(cost: depletion events per episode of the training rollouts, mean over the last quarter of the updates; "
           f"settled: lambda moved by at most {100 * LAMBDA_SETTLED:.0f}% of its value over the last quarter)")
    return Table("table_lagrangian_runs", cap, cols, rows, {"runs": [{k: v for k, v in x.items() if k != "run"} for x in lag]})
