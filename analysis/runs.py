"""Reading run directories (and nothing else): tolerant of unfinished runs and a torn last line."""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

from fleetbench.common import ConfigError
from fleetbench.common.rundir import RUN_FILES, RunDir, read_metrics

__all__ = ["Run", "read_runs", "scan_runs", "read_metrics", "CONSTRAINT_HANDLING"]

#: The kinds of constraint handling a run's traits name (algorithms/base.py; analysis reads run
#: directories only, so it keeps its own copy of the vocabulary).
CONSTRAINT_HANDLING = ("none", "mask", "replacement", "lagrangian")


@dataclass
class Run:
    path: Path
    algo: str
    scenario: str
    seed: int
    tag: str
    config: dict
    updates: list[dict] = field(default_factory=list)
    evals: list[dict] = field(default_factory=list)
    done: bool = False
    stopped_early: bool = False  # DONE says the run met its early-stopping rule before its budget

    @property
    def traits(self) -> dict:
        """What the run's arm is: config.json's ``traits`` (the algorithm's declaration, recorded
        since runs record it), else what the recorded configs say for runs made before: a cost
        limit is a Lagrangian, a policy that applies the mask masks, and an unmasked policy under
        a scenario mask is action replacement."""
        t = self.config.get("traits")
        if isinstance(t, dict) and t.get("constraint") in CONSTRAINT_HANDLING:
            return t
        ac = self.config.get("algo_config") if isinstance(self.config.get("algo_config"), dict) else {}
        sc = self.config.get("scenario_config") if isinstance(self.config.get("scenario_config"), dict) else {}
        uses_mask = bool(ac.get("use_mask", False))
        if "cost_limit" in ac:
            kind = "lagrangian"
        elif uses_mask:
            kind = "mask"
        elif sc.get("mask", "off") != "off":
            kind = "replacement"
        else:
            kind = "none"
        return {"constraint": kind, "uses_mask": uses_mask, "uses_cost": kind == "lagrangian"}

    @property
    def num_agents(self) -> int:
        return int(self.config["scenario_config"]["num_agents"])

    @property
    def cum_depletions(self) -> float:
        """Depletion events paid in training up to the last update (NaN before the first)."""
        return float(self.updates[-1].get("cum_depletions", float("nan"))) if self.updates else float("nan")

    @property
    def env_steps(self) -> int:
        return self.updates[-1]["env_steps"] if self.updates else 0

    def series(self, key: str, kind: str = "eval") -> tuple[list[int], list[float]]:
        rows = self.evals if kind == "eval" else self.updates
        pts = [(r["env_steps"], r[key]) for r in rows if r.get(key) is not None]
        return [p[0] for p in pts], [float(p[1]) for p in pts]


def scan_runs(root: str | Path) -> tuple[list[Run], list[tuple[Path, str]]]:
    """(runs, skipped): every run directory under ``root``, and every directory that looks like
    a run (it holds one of RUN_FILES) but cannot be read, with the reason."""
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"runs: {root} is not a directory")
    candidates = sorted({p.parent for name in RUN_FILES for p in root.rglob(name)
                         if not any(q in RUN_FILES for q in p.parent.relative_to(root).parts)})
    runs, skipped = [], []
    for d in candidates:
        rd = RunDir(d)
        try:
            cfg = rd.read_config()
        except ConfigError as exc:
            skipped.append((d, "config.json is " + str(exc).rsplit(" is ", 1)[-1]))
            continue
        if cfg is None:
            skipped.append((d, "no config.json"))
            continue
        try:
            algo, scenario, seed = cfg["algo"], cfg["scenario"], cfg["seed"]
            if not (isinstance(algo, str) and isinstance(scenario, str) and isinstance(seed, int)
                    and not isinstance(seed, bool)):
                raise TypeError
        except (KeyError, TypeError, ValueError):
            if rd.log_path.exists() or rd.ckpt_dir.exists():
                skipped.append((d, "config.json lacks algo/scenario (strings) or seed (an integer)"))
            continue  # some other tool's config.json
        sc = cfg.get("scenario_config")
        if not isinstance(sc, dict) or not isinstance(sc.get("num_agents"), int) or sc["num_agents"] < 1:
            skipped.append((d, "config.json: scenario_config lacks num_agents (an integer >= 1)"))
            continue
        if not rd.log_path.is_file():
            skipped.append((d, "no metrics.jsonl"))
            continue
        try:
            rows = rd.read_log()
        except ConfigError as exc:
            skipped.append((d, str(exc).removeprefix("runs: ")))
            continue
        if not rows:
            skipped.append((d, "metrics.jsonl is empty"))
            continue
        m = re.fullmatch(r"seed\d+-(.+)", d.name)  # matrix variants live in seed<S>-<tag> directories
        tag = m.group(1) if m else ""
        if _trial(d, root):  # Optuna trials (A.2, fleetbench tune) are not part of the comparison
            tag = "study"
        done = rd.done()
        runs.append(Run(d, algo, scenario, seed, tag, cfg, [r for r in rows if r.get("kind") == "update"],
                        [r for r in rows if r.get("kind") == "eval"], done is not None,
                        bool((done or {}).get("stopped_early"))))
    # a copy of a run (a backup, a folder renamed) is not another seed: the first by path counts
    first: dict[tuple, Path] = {}
    unique = []
    for r in runs:
        key = (r.algo, r.scenario, r.seed, r.tag)
        if r.tag == "study":  # a study's trials share algo, scenario and seed by design: none is a copy
            unique.append(r)
            continue
        if key in first:
            skipped.append((r.path, f"duplicate of {first[key]} (same algo, scenario, seed and tag)"))
        else:
            first[key] = r.path
            unique.append(r)
    return unique, skipped


def _trial(d: Path, root: Path) -> bool:
    """A trial of an Optuna study: under a ``studies`` folder (A.2), or a ``trial_NNN`` folder beside a
    ``tune.journal`` or a ``confirm/<candidate>/seed<S>`` run of its confirmation (``fleetbench tune``)."""
    return "studies" in d.relative_to(root).parts or (re.fullmatch(r"trial_\d+", d.name) is not None
                                                      and (d.parent / "tune.journal").exists()) or (
        d.parent.parent.name == "confirm" and (d.parent.parent.parent / "tune.journal").exists())


def read_runs(root: str | Path, strict: bool = False, warn=None, skipped_out: list | None = None,
              finished_only: bool = False) -> list[Run]:
    """Every readable run directory under ``root``. A directory that looks like a run but cannot
    be read is never dropped silently: it is reported through ``warn`` (default: one line each on
    stderr) and appended to ``skipped_out`` as (directory, reason), or with ``strict`` it is an error.
    ``finished_only``: only runs with DONE, which is what a fresh clone of committed results holds
    while a matrix is still training in this working tree."""
    runs, skipped = scan_runs(root)
    if finished_only:  # an unfinished run that cannot be read yet (just started) is not "left out" either
        runs = [r for r in runs if r.done]
        skipped = [(d, why) for d, why in skipped if RunDir(d).done() is not None]
    if skipped_out is not None:
        skipped_out.extend(skipped)
    if skipped:
        if strict:
            d, why = skipped[0]
            raise ConfigError(f"runs: {d} cannot be read ({why}); {len(skipped)} such run(s) (--strict)")
        warn = warn or (lambda line: print(line, file=sys.stderr))
        for d, why in skipped:
            warn(f"analysis: skipped {d} ({why})")
    if not runs:
        raise ConfigError(f"runs: no fleetbench run directories under {root} (each run has a config.json)")
    return runs
