"""Tuning objectives: what ``fleetbench tune`` and a profile's picks maximise, from a run's greedy
evaluations (goal completion, mean battery and depletion rate, as episode means).

- ``"a2"``: the paper's A.2, 0.4 goal completion + 0.4 mean battery - 0.2 depletion rate. It pays
  for battery left over, so where the constraint binds a strategy whose doomed robots never move
  ("doomed-stay", bench/audit.py) scores above the intended one: it pays for idling. Kept for the
  paper's A.2 study and for the studies and picks made with it.
- ``"constrained"``: lexicographic, feasibility first: goal completion where the depletion rate is
  within the benchmark's limit (``DEPLETION_LIMIT`` per robot-episode, the Lagrangian arms' default
  cost limit), and minus the depletion rate otherwise, below every feasible score. Battery left
  over earns nothing, and no depletion buys completion.

``fleetbench audit --objective NAME`` scores every scripted strategy under an objective, and
``fleetbench tune`` refuses one under which a strategy beats the intended one
(``audit.objective_audit``).
"""

from __future__ import annotations

from typing import Callable

__all__ = ["OBJECTIVES", "DESCRIPTIONS", "DEPLETION_LIMIT", "score", "last3"]

#: The benchmark's constraint: depletions per robot-episode a method may pay (MAPPOLagConfig.cost_limit).
DEPLETION_LIMIT = 0.02


def _a2(m: dict) -> float:
    return 0.4 * m["goal_completion"] + 0.4 * m["mean_battery"] - 0.2 * m["depletion_rate"]


def _constrained(m: dict) -> float:
    dep = m["depletion_rate"]
    return float(m["goal_completion"]) if dep <= DEPLETION_LIMIT else -float(dep)


OBJECTIVES: dict[str, Callable[[dict], float]] = {"a2": _a2, "constrained": _constrained}
DESCRIPTIONS = {
    "a2": "0.4*goal_completion + 0.4*mean_battery - 0.2*depletion_rate (mean of the last 3 greedy evals)",
    "constrained": (f"goal_completion if depletion_rate <= {DEPLETION_LIMIT} per robot-episode, else "
                    "-depletion_rate (means of the last 3 greedy evals)"),
}


def score(name: str, metrics: dict) -> float:
    """The objective ``name`` of episode-mean ``metrics``."""
    return OBJECTIVES[name](metrics)


def last3(rows: list[dict], name: str = "a2") -> float:
    """The objective of a run's log over its last three greedy evaluations (less noisy than one):
    "a2" (linear) as the mean of the three scores, as its studies were scored; any other of the
    three evaluations' mean metrics."""
    evs = [r for r in rows if r.get("kind") == "eval"][-3:]
    if name == "a2":
        return float(sum(_a2(e) for e in evs) / len(evs))
    means = {k: sum(float(e[k]) for e in evs) / len(evs) for k in ("goal_completion", "mean_battery", "depletion_rate")}
    return float(score(name, means))
