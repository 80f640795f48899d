"""``fleetbench sweep``: a grid of settings x seeds for any registered algorithm and scenario,
run through the same matrix as ``reproduce`` (process pool or Ray, resumable, its own folder),
then a sensitivity figure and table: each headline metric against each swept value, mean over
seeds with a 95% bootstrap band. A grid over ``scenario`` (fleet sizes) gives the scaling figure
too, with N on the x axis.

    fleetbench sweep --algo ippo --scenario navigation-n4 --grid lr=0.0005,0.002 --seeds 0 1 \\
        --steps 16000 --runs runs/sweep-ippo-lr
"""

from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fleetbench.common import ConfigError, atomic_write_text, files

__all__ = ["SweepPlan", "plan", "sweep", "sensitivity", "METRICS"]

#: (label, how a run's value is read): the last greedy evaluation, or the training rollouts of the
#: last half of the run (depletions per robot-episode, where the constraint is paid for).
METRICS = (("goal completion (last eval)", "goal_completion"),
           ("depletions per robot-episode (training, last half)", "train_depletion_rate"),
           ("final battery (last eval)", "mean_battery"))
SWEEP_FILE = "sweep.json"


@dataclass(frozen=True)
class SweepPlan:
    algo: str
    scenarios: tuple[str, ...]
    grid: tuple[tuple[str, tuple[str, ...]], ...]  # (key, values) in command-line order, "scenario" excluded
    seeds: tuple[int, ...]
    steps: int
    overrides: tuple[tuple[str, str], ...]

    def jobs(self):
        from .matrix import Job

        keys = [k for k, _ in self.grid]
        out = []
        for seed in self.seeds:  # seed-major: a sweep stopped part of the way holds every point at its first seeds
            for combo in itertools.product(*[v for _, v in self.grid]) if self.grid else [()]:
                point = dict(zip(keys, combo))
                tag = "sweep-" + "-".join(_slug(k) + _slug(v) for k, v in point.items()) if point else "sweep"
                ov = tuple(sorted({**dict(self.overrides), **point}.items()))
                for scen in self.scenarios:
                    out.append(Job(self.algo, scen, seed, self.steps, ov, tag))
        return out

    def to_json(self) -> dict:
        return {"algo": self.algo, "scenarios": list(self.scenarios), "grid": {k: list(v) for k, v in self.grid},
                "seeds": list(self.seeds), "steps": self.steps, "overrides": dict(self.overrides)}


def _slug(s: str) -> str:
    """A folder-safe spelling of a grid key or value; a sign is spelled out ("-1" -> "m1", "1e+3" ->
    "1ep3"), so that values differing only in it do not share a folder."""
    s = str(s).replace("-", "m").replace("+", "p")
    return re.sub(r"[^A-Za-z0-9.]+", "_", s).strip("_")


def parse_grid(items: list[str]) -> dict[str, list[str]]:
    """``KEY=V1,V2,...`` items -> {key: values}; one-line errors for a malformed item."""
    grid: dict[str, list[str]] = {}
    for it in items:
        key, sep, vals = it.partition("=")
        values = [v.strip() for v in vals.split(",") if v.strip()]
        if not sep or not key.strip() or not values:
            raise ConfigError(f"grid: expected KEY=V1,V2,..., got {it!r}")
        if key in grid:
            raise ConfigError(f"grid: {key} is given twice")
        if len(set(values)) != len(values):
            raise ConfigError(f"grid: {key} repeats a value ({vals})")
        grid[key.strip()] = values
    if not grid:
        raise ConfigError("grid: give at least one --grid KEY=V1,V2,...")
    return grid


def plan(algo: str, scenario: str, grid: dict[str, list[str]], seeds: list[int], steps: int,
         overrides: dict[str, str] | None = None) -> SweepPlan:
    """The sweep's jobs, every grid point resolved once up front (a bad key or value is the
    one-line error before anything runs)."""
    from .identity import resolve

    if not seeds or len(set(seeds)) != len(seeds) or any(s < 0 for s in seeds):
        raise ConfigError(f"seeds: must be distinct integers >= 0, got {seeds!r}")
    if not isinstance(steps, int) or steps < 1:
        raise ConfigError(f"steps: must be an integer >= 1, got {steps!r}")
    grid = dict(grid)
    scens = tuple(grid.pop("scenario", [scenario]))
    overrides = dict(overrides or {})
    clash = sorted(set(grid) & set(overrides))
    if clash:
        raise ConfigError(f"grid: {clash[0]} is both swept and set with --set")
    p = SweepPlan(algo, scens, tuple((k, tuple(v)) for k, v in grid.items()), tuple(int(s) for s in seeds), steps,
                  tuple(sorted(overrides.items())))
    tags: dict[tuple, tuple] = {}
    points: dict[str, str] = {}
    for job in p.jobs():
        if job.seed != p.seeds[0]:
            continue
        key = (job.scenario, job.tag)
        if key in tags and tags[key] != job.overrides:  # two points, one folder: one of them never finishes
            raise ConfigError(f"grid: two points would share the run folder tag {job.tag!r} ({dict(tags[key])} and "
                              f"{dict(job.overrides)}); write the values so that they differ in letters and digits")
        tags[key] = job.overrides
        h = resolve(job.algo, job.scenario, job.seed, dict(job.overrides)).config_hash()
        if h in points:  # 0.001 and 1e-3: one setting counted twice
            raise ConfigError(f"grid: the points {points[h]} and {job.tag} are the same setting")
        points[h] = job.tag
    return p


def sweep(p: SweepPlan, runs: str | Path, backend: str = "process", workers: int | None = None,
          out: str | Path | None = None, echo=print) -> dict:
    from .matrix import run_matrix

    runs = Path(runs)
    with files.root(runs):
        return _sweep(p, runs, backend, workers, out, echo)


def _sweep(p: SweepPlan, runs: Path, backend: str, workers: int | None, out, echo) -> dict:
    from .matrix import run_matrix

    files.make_dirs(runs)
    files.check(out or runs / "figures")  # refused now, not after hours of training
    old = runs / SWEEP_FILE
    if old.exists():
        try:
            same = json.loads(old.read_text()) == p.to_json()
        except ValueError:
            same = False
        if not same:
            raise ConfigError(f"runs: {runs} holds another sweep ({SWEEP_FILE} differs); use another --runs")
    atomic_write_text(old, json.dumps(p.to_json(), indent=2) + "\n")
    records = run_matrix(p.jobs(), runs, backend=backend, workers=workers, echo=echo)
    written = sensitivity(runs, out or runs / "figures")
    return {"runs": str(runs), "jobs": len(records), "ran": sum(r["status"] == "ran" for r in records),
            "already_done": sum(r["status"] != "ran" for r in records), **written}


def _value_of(run, key: str):
    """The setting ``key`` as the run recorded it (config.json), for the x axis."""
    cfg = run.config
    if key == "scenario":
        return int(cfg["scenario_config"]["num_agents"])
    if key.startswith("env."):
        return cfg["scenario_config"].get(key[4:])
    if key.startswith("train."):
        return cfg.get("trainer_config", {}).get(key[6:])
    return cfg.get("algo_config", {}).get(key)


def _run_metric(run, key: str) -> float:
    from fleetbench.analysis.tables import phase_mean

    if key.startswith("train_"):
        return phase_mean(run, key, 0.5, 1.0)
    return float(run.evals[-1][key]) if run.evals and run.evals[-1].get(key) is not None else float("nan")


def sensitivity(runs: str | Path, out: str | Path) -> dict:
    """The sensitivity figure (one row per swept key, one panel per metric; other keys averaged
    over) and its table (every grid point, mean [95% bootstrap interval] over seeds), from the
    sweep's run directories; with a swept ``scenario``, N is the x axis (the scaling figure)."""
    from fleetbench.analysis.runs import read_runs

    runs, out = Path(runs), Path(out)
    try:
        desc = json.loads((runs / SWEEP_FILE).read_text())
    except (OSError, ValueError):
        raise ConfigError(f"runs: {runs} has no readable {SWEEP_FILE} (not a sweep folder)") from None
    keys = list(desc["grid"]) + (["scenario"] if len(desc["scenarios"]) > 1 else [])
    rs = [r for r in read_runs(runs) if r.tag.startswith("sweep") and r.algo == desc["algo"]]
    if not rs:
        raise ConfigError(f"runs: no finished sweep runs under {runs}")

    # the table: every grid point
    points: dict[tuple, list] = {}
    for r in rs:
        points.setdefault(tuple(_value_of(r, k) for k in keys), []).append(r)
    head = keys + [label for label, _ in METRICS] + ["seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    table = {}
    for pt in sorted(points, key=lambda t: tuple(str(x) for x in t)):
        g = points[pt]
        cells = []
        for label, key in METRICS:
            m, lo, hi, n = _cell([_run_metric(r, key) for r in g])
            table.setdefault(str(pt), {})[key] = [m, lo, hi]
            cells.append("n/a" if not np.isfinite(m) else f"{m:.3f}" + (f" [{lo:.3f}, {hi:.3f}]" if n > 1 else " (1 seed)"))
        lines.append("| " + " | ".join(str(x) for x in pt) + " | " + " | ".join(cells) + f" | {len(g)} |")
    caption = (f"Sweep of {desc['algo']} on {', '.join(desc['scenarios'])}: {', '.join(keys)} x seeds "
               f"{desc['seeds']}, {desc['steps']:,} env steps each; mean over seeds [95% bootstrap interval]")
    files.make_dirs(out)
    atomic_write_text(out / "sensitivity.md", f"**{caption}**\n\n" + "\n".join(lines) + "\n")

    # the figures: one row per key, the other keys averaged over (per seed, then over seeds);
    # a swept scenario also gets its own scaling figure, N on the x axis
    figs = _draw(rs, keys, out, "sensitivity", caption)
    if "scenario" in keys:
        figs += _draw(rs, ["scenario"], out, "scaling", caption)
    return {"figures": figs, "table": str(out / "sensitivity.md"), "points": table}


def _cell(vals) -> tuple[float, float, float, int]:
    """Mean over seeds, its 95% bootstrap interval, and how many seeds had a value."""
    from fleetbench.analysis.stats import bootstrap_mean_ci

    m, lo, hi = bootstrap_mean_ci(vals)
    return m, lo, hi, int(np.isfinite(np.asarray(vals, dtype=float)).sum())


def _draw(rs, keys: list[str], out: Path, name: str, caption: str) -> list[str]:
    from fleetbench.analysis.figures import BAND, pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(len(keys), len(METRICS), figsize=(4.2 * len(METRICS), 3.2 * len(keys)), squeeze=False)
    for i, k in enumerate(keys):
        xs = sorted({_value_of(r, k) for r in rs}, key=lambda v: (not isinstance(v, (int, float)), v))
        numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs)
        at = xs if numeric else list(range(len(xs)))
        for j, (label, key) in enumerate(METRICS):
            ax = axes[i, j]
            stats = []
            for x in xs:
                per_seed: dict[int, list] = {}
                for r in rs:
                    if _value_of(r, k) == x:
                        per_seed.setdefault(r.seed, []).append(_run_metric(r, key))
                stats.append(_cell([float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
                                   for v in map(np.asarray, per_seed.values())]))
            m = np.array([s[0] for s in stats])
            lo, hi = np.array([s[1] for s in stats]), np.array([s[2] for s in stats])
            if not np.isfinite(m).any():
                ax.plot(at, np.zeros(len(at)), alpha=0)  # the x axis still spans the swept values
            ax.plot(at, m, "o-", color="C0")
            ax.fill_between(at, lo, hi, color="C0", alpha=0.25, lw=0)
            if numeric and min(xs) > 0 and max(xs) / min(xs) >= 4:
                ax.set_xscale("log")
                ax.minorticks_off()
            ax.set_xticks(at, [f"{x:g}" if numeric else str(x) for x in xs])
            if not np.isfinite(m).any():
                ax.text(0.5, 0.5, "no data (no training episode finished)", transform=ax.transAxes, ha="center",
                        fontsize=8, color="gray")
            ax.set_xlabel("fleet size N" if k == "scenario" else k)
            ax.set_title(label, fontsize=9)
            ax.grid(alpha=0.3)
    fig.suptitle(f"{caption.split('; mean over seeds')[0]}\n{BAND}", fontsize=9)
    fig.tight_layout()
    paths = save_figure(fig, out, name)
    plt.close(fig)
    return paths
