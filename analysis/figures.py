"""The paper's figures (2-7, 9, 10) and a masking-versus-Lagrangian figure, as PNG and PDF."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .runs import Run
from .tables import ALGO_ORDER, LAGRANGE_SET, group, main_scenario

COLORS = {"mappo": "#d62728", "ea-mappo": "#ff7f0e", "sea-mappo": "#2ca02c", "mappo-lag": "#1f77b4",
          "mappo-pidlag": "#9467bd"}

FIGURES = [  # (file, eval key, y label, title)
    ("fig2_goal_completion", "goal_completion", "goal completion", "Goal completion (greedy evaluation)"),
    ("fig3_depletion_rate", "depletion_rate", "depletion rate", "Depletion rate (greedy evaluation)"),
    ("fig4_mean_battery", "mean_battery", "mean final battery", "Mean fleet battery at episode end"),
    ("fig5_battery_variance", "battery_variance", "battery variance", "Fleet battery variance at episode end"),
    ("fig6_readiness", "readiness", "fleet readiness", "Fleet readiness (battery above b_mask)"),
    ("fig7_returns", "return", "episode return (mean over agents)",
     "Episode returns (each method's own reward; SEA-MAPPO's per-step survival bonus makes shorter, successful episodes earn less)"),
]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out_dir: Path, name: str) -> list[str]:
    from common import atomic_write

    paths = []
    for ext in ("png", "pdf"):
        p = out_dir / f"{name}.{ext}"
        atomic_write(p, lambda tmp, e=ext: fig.savefig(tmp, dpi=130, format=e, bbox_inches="tight"))
        paths.append(str(p))
    return paths


def _band(runs: list[Run], key: str):
    """Mean and the min-max band over seeds on the evaluation grid they share."""
    series = [r.series(key) for r in runs]
    series = [s for s in series if s[0]]
    if not series:
        return None
    n = min(len(s[0]) for s in series)
    x = np.array(series[0][0][:n])
    y = np.array([s[1][:n] for s in series])
    return x, y.mean(axis=0), y.min(axis=0), y.max(axis=0), len(series)


def _curves(ax, g: dict[str, list[Run]], key: str, algos: list[str]) -> int:
    seeds = 0
    for a in algos:
        b = _band(g[a], key)
        if b is None:
            continue
        x, m, lo, hi, k = b
        seeds = max(seeds, k)
        ax.plot(x, m, color=COLORS.get(a), label=f"{a} ({k} seed{'s' if k > 1 else ''})", lw=1.8)
        if k > 1:
            ax.fill_between(x, lo, hi, color=COLORS.get(a), alpha=0.18, lw=0)
    ax.set_xlabel("environment steps")
    ax.grid(alpha=0.3)
    return seeds


def make_figures(runs: list[Run], out_dir: Path) -> list[str]:
    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    scen = main_scenario(runs)
    g = group(runs, scen)
    algos = [a for a in ALGO_ORDER if a in g] + sorted(set(g) - set(ALGO_ORDER))
    budget = max(r.env_steps for v in g.values() for r in v)
    written = []
    for name, key, ylabel, title in FIGURES:
        fig, ax = plt.subplots(figsize=(7, 4.2))
        seeds = _curves(ax, g, key, algos)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}\n{scen}, budget {budget:,} steps, line = mean, band = min-max over seeds "
                     f"(up to {seeds})", fontsize=9)
        if key in ("goal_completion", "depletion_rate", "readiness"):
            ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=8)
        written += _save(fig, out_dir, name)
        plt.close(fig)
    # Figures 9 and 10: SEA-MAPPO across fleet sizes
    sea = [r for r in runs if r.algo == "sea-mappo" and not r.tag and r.evals]
    sizes = sorted({r.num_agents for r in sea})
    for name, key, ylabel, title in [("fig9_returns_by_fleet_size", "return", "episode return per agent",
                                      "SEA-MAPPO returns across fleet sizes"),
                                     ("fig10_mean_battery_by_fleet_size", "mean_battery", "mean final battery",
                                      "SEA-MAPPO mean battery across fleet sizes")]:
        fig, ax = plt.subplots(figsize=(7, 4.2))
        cmap = plt.cm.viridis(np.linspace(0.1, 0.85, max(len(sizes), 1)))
        for c, n in zip(cmap, sizes):
            b = _band([r for r in sea if r.num_agents == n], key)
            if b is None:
                continue
            x, m, lo, hi, k = b
            ax.plot(x, m, color=c, label=f"N = {n} ({k} seed{'s' if k > 1 else ''})")
            if k > 1:
                ax.fill_between(x, lo, hi, color=c, alpha=0.2, lw=0)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}\n(mean over agents of each agent's episode return; the per-step survival bonus "
                     f"makes shorter, successful episodes earn less)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        written += _save(fig, out_dir, name)
        plt.close(fig)
    # masking versus Lagrangian: cumulative training depletions and greedy depletion rate
    lag = [a for a in LAGRANGE_SET if a in g]
    if lag:
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.2))
        for a in lag:
            xs = [np.array([u["env_steps"] for u in r.updates]) for r in g[a]]
            ys = [np.array([u["cum_depletions"] for u in r.updates]) for r in g[a]]
            n = min(len(x) for x in xs)
            ax.plot(xs[0][:n], np.mean([y[:n] for y in ys], axis=0), color=COLORS.get(a), label=f"{a} ({len(xs)} seeds)")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("cumulative depletion events (training)")
        ax.set_title("Depletions paid while learning", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        _curves(bx, g, "depletion_rate", lag)
        bx.set_ylabel("depletion rate (greedy evaluation)")
        bx.set_title("Constraint at evaluation", fontsize=10)
        bx.legend(fontsize=8)
        fig.suptitle(f"Predictive masking (SEA-MAPPO) versus Lagrangian constraints, {scen}", fontsize=10)
        written += _save(fig, out_dir, "fig_masking_vs_lagrangian")
        plt.close(fig)
    return written
