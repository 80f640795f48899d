"""The penalty envelope: what a Lagrangian arm reaches with its multiplier frozen (``lambda_rule =
"fixed"``) at several values, from run directories. At one budget the frozen points bound what any
multiplier schedule of that arm can reach there: an adaptive arm far below them (less goal
completion at no fewer depletions) has a dynamics problem; one on them is as good as a penalty can
be. Each point: goal completion at the end of training (mean of the last 3 greedy evaluations) and
training depletions per robot-episode in the last quarter of training, means over seeds with 95%
seed-bootstrap intervals.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from .rules import difference
from .runs import Run
from .stats import bootstrap_mean_ci
from .tables import Table, arm_of, converged

__all__ = ["is_frozen", "frozen_scenario", "last_quarter_depletions", "envelope", "envelope_table", "verdict"]


def is_frozen(run: Run) -> bool:
    """A Lagrangian run whose multiplier stayed at its initial value."""
    ac = run.config.get("algo_config") or {}
    return run.traits["constraint"] == "lagrangian" and ac.get("lambda_rule") == "fixed"


def last_quarter_depletions(run: Run) -> float:
    """Training depletions per robot-episode over the last quarter of the run's updates (episode-
    weighted where the rows say how many episodes ended)."""
    rows = run.updates[int(0.75 * len(run.updates)):]
    pts = [(r["train_depletion_rate"], r.get("episodes") or 1) for r in rows if r.get("train_depletion_rate") is not None]
    if not pts:
        return float("nan")
    w = np.array([p[1] for p in pts], dtype=float)
    return float(np.sum(w * np.array([p[0] for p in pts])) / np.sum(w))


def _ci(t: tuple[float, float, float], digits: int) -> str:
    m, lo, hi = t
    return "n/a" if not np.isfinite(m) else f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _point(runs: list[Run]) -> dict:
    gc = [converged(r, "goal_completion") for r in runs]
    dep = [last_quarter_depletions(r) for r in runs]
    return {"seeds": len(runs), "gc": gc, "dep": dep, "gc_ci": bootstrap_mean_ci(gc), "dep_ci": bootstrap_mean_ci(dep),
            "runs": runs}


def envelope(runs: list[Run], scenario: str) -> list[dict]:
    """The frozen-multiplier points of ``scenario``, by lambda (one algorithm's: the first by name
    with frozen runs, unless the points of several are asked for by filtering ``runs``)."""
    by = defaultdict(list)
    for r in runs:
        if r.scenario == scenario and is_frozen(r) and r.updates:
            by[(r.algo, float(r.config["algo_config"]["lambda_init"]))].append(r)
    return [{"algo": algo, "lambda": lam, **_point(rs)} for (algo, lam), rs in sorted(by.items())]


def frozen_scenario(runs: list[Run]) -> str | None:
    """The scenario with the most frozen-multiplier runs (None: there are none)."""
    counts: dict[str, int] = defaultdict(int)
    for r in runs:
        if is_frozen(r):
            counts[r.scenario] += 1
    return max(sorted(counts), key=lambda s: counts[s]) if counts else None


def envelope_table(runs: list[Run], scenario: str | None = None) -> Table | None:
    scenario = scenario or frozen_scenario(runs)
    if scenario is None:
        return None
    pts = envelope(runs, scenario)
    if not pts:
        return None
    rows = [[p["algo"], f"{p['lambda']:g}", _ci(p["gc_ci"], 3), _ci(p["dep_ci"], 4), p["seeds"]]
            for p in pts]
    cap = (f"The penalty envelope ({scenario}): each Lagrangian arm with its multiplier frozen at lambda, goal "
           "completion at the end of training (last 3 greedy evaluations) and training depletions per robot-episode "
           "in the last quarter; mean over seeds [95% bootstrap CI]. No multiplier schedule of the arm does better "
           "than these points at this budget")
    return Table("table_envelope", cap, ["arm", "lambda", "goal completion", "depletions / robot-episode, last quarter",
                                         "seeds"], rows, {"points": [{k: v for k, v in p.items() if k != "runs"} for p in pts]})


def verdict(runs: list[Run], scenario: str, arm: str) -> str:
    """Where an adaptive Lagrangian arm stands against the envelope, decided by intervals: below it
    where a frozen point has decidedly more goal completion at no more depletions (or decidedly
    fewer depletions at no less completion), else on it."""
    pts = envelope(runs, scenario)
    mine = [r for r in runs if r.scenario == scenario and arm_of(r) == arm and not is_frozen(r) and r.updates]
    if not pts or not mine:
        return "no envelope or no runs of the arm"
    p = _point(mine)
    over = []
    for e in pts:
        d_gc, d_dep = difference(e["gc"], p["gc"]), difference(e["dep"], p["dep"])
        more_gc, fewer_dep = not d_gc.tie and d_gc.d > 0, not d_dep.tie and d_dep.d < 0
        worse_gc, more_dep = not d_gc.tie and d_gc.d < 0, not d_dep.tie and d_dep.d > 0
        if (more_gc and not more_dep) or (fewer_dep and not worse_gc):
            over.append(e)
    here = f"goal completion {_ci(p['gc_ci'], 3)} at {_ci(p['dep_ci'], 4)} depletions per robot-episode"
    if over:
        return (f"below the envelope: {here}; frozen " + ", ".join(
            f"lambda = {e['lambda']:g} ({_ci(e['gc_ci'], 3)} at {_ci(e['dep_ci'], 4)})" for e in over)
            + " does better")
    return f"on the envelope: {here}; no frozen multiplier does decidedly better"
