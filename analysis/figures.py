"""The paper's figures (2-7, 9, 10) and the masking-versus-Lagrangian figures, as PNG and PDF.

Every curve is the mean over seeds with a 95% bootstrap confidence band (seeds resampled with
replacement, 2,000 resamples, a fixed random state), never a min-max band. Arms differ by colour
(the algorithm), line style (the variant) and marker, so the figures read in greyscale too.
Files are byte-for-byte reproducible: no timestamps in the PDF or PNG metadata.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fleetbench.common import files

from .runs import Run
from .stats import bootstrap_mean_ci
from .tables import _algos, constraint_arm, constraint_kinds, group, main_scenario, scaling_arm, arm_of, sweep_points

COLORS = {"mappo": "#d62728", "ea-mappo": "#ff7f0e", "sea-mappo": "#2ca02c", "mappo-lag": "#1f77b4",
          "mappo-pidlag": "#9467bd", "mappo-replace": "#8c564b", "mappo-replace-penalty": "#e377c2",
          "ippo": "#17becf"}
STYLES = {"": "-", "invariant": "--", "mask-only": ":", "timedrain": "-."}
MARKERS = {"mappo": "o", "ea-mappo": "s", "sea-mappo": "^", "mappo-lag": "D", "mappo-pidlag": "v",
           "mappo-replace": "<", "mappo-replace-penalty": ">", "ippo": "h"}
TAG_MARKERS = {"invariant": "P", "mask-only": "X"}
#: For arms not named above (a user's plugin): picked by a stable hash of the name, so a figure
#: regenerates byte for byte and two plugins rarely share both colour and marker.
SPARE_COLORS = ("#bcbd22", "#7f7f7f", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd")
SPARE_MARKERS = ("*", "d", "p", "H", "8", "1", "2", "3")

FIGURES = [  # (file, eval key, y label, title, y range)
    ("fig2_goal_completion", "goal_completion", "goal completion (fraction of robots at their goal)",
     "Goal completion (greedy evaluation, 64 test episodes)", (-0.02, 1.02)),
    ("fig3_depletion_rate", "depletion_rate", "depletion rate (fraction of the fleet lost per episode)",
     "Depletion rate (greedy evaluation)", (-0.02, 1.02)),
    ("fig4_mean_battery", "mean_battery", "mean final battery (fraction of capacity)",
     "Mean fleet battery at episode end (greedy evaluation)", None),
    ("fig5_battery_variance", "battery_variance", "battery variance (fraction of capacity squared)",
     "Fleet battery variance at episode end (greedy evaluation)", None),
    ("fig6_readiness", "readiness", "fleet readiness (fraction of robots above b_mask)",
     "Fleet readiness at episode end (greedy evaluation)", (-0.02, 1.02)),
    ("fig7_returns", "return", "episode return (mean over agents; each method's own reward)",
     "Episode returns (not comparable across methods: SEA-MAPPO's survival bonus pays per step)", None),
]

BAND = "line = mean over seeds, band = 95% bootstrap CI"


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out_dir: Path, name: str) -> list[str]:
    """PNG and PDF, without the creation date or software version in their metadata."""
    from fleetbench.common import atomic_write

    paths = []
    meta = {"png": {"Software": None}, "pdf": {"CreationDate": None, "Producer": None, "Creator": None}}
    for ext in ("png", "pdf"):
        p = out_dir / f"{name}.{ext}"
        atomic_write(p, lambda tmp, e=ext: fig.savefig(tmp, dpi=130, format=e, bbox_inches="tight", metadata=meta[e]))
        paths.append(str(p))
    return paths


def style(arm: str) -> dict:
    """Colour (the algorithm), line style (the variant) and marker: distinct for every arm."""
    import zlib

    algo, _, tag = arm.partition("/")
    h = zlib.crc32(algo.encode())
    return {"color": COLORS.get(algo, SPARE_COLORS[h % len(SPARE_COLORS)]), "ls": STYLES.get(tag, "-."),
            "marker": TAG_MARKERS.get(tag, MARKERS.get(algo, SPARE_MARKERS[(h // 8) % len(SPARE_MARKERS)])),
            "phase": zlib.crc32(arm.encode()) % 7}


def band(runs: list[Run], key: str, kind: str = "eval"):
    """(x, mean, low, high, seeds) over the evaluation grid the runs share, or None."""
    series = [r.series(key, kind) for r in runs]
    series = [s for s in series if s[0]]
    if not series:
        return None
    n = min(len(s[0]) for s in series)
    x = np.array(series[0][0][:n])
    y = np.array([s[1][:n] for s in series])
    ci = np.array([bootstrap_mean_ci(y[:, j]) for j in range(n)])
    return x, ci[:, 0], ci[:, 1], ci[:, 2], len(series)


def _legend(ax, **kw) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _no_data(ax, what: str) -> None:
    """An axes that nothing was drawn on says so, instead of showing empty 0-1 axes."""
    ax.text(0.5, 0.5, f"no data: {what}", ha="center", va="center", transform=ax.transAxes, fontsize=8,
            color="0.35", wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _steps_formatter():
    """Env-step ticks: thousands as "12k" on budgets where that reads better, plain below 10,000
    (a smoke run's 240 steps are not "0.24k")."""
    from matplotlib.ticker import FuncFormatter

    def fmt(v, _):
        return f"{v / 1000:g}k" if abs(v) >= 10_000 else f"{v:g}"
    return FuncFormatter(fmt)


def _curve(ax, arm: str, b, label: str | None = None, under: int = 0) -> None:
    """One arm's mean and band. Identical curves still show every arm: the markers start at a
    per-arm phase, and an arm drawn ``under`` others gets a wider line and larger hollow markers,
    so the ones on top leave it visible around them."""
    x, m, lo, hi, k = b
    st = style(arm)
    every = max(1, len(x) // 10)
    ax.plot(x, m, color=st["color"], ls=st["ls"], marker=st["marker"], markevery=(st["phase"] * every // 7, every),
            ms=4 + 1.6 * under, mfc="none", mew=1.2, lw=1.6 + 1.1 * under,
            label=label or f"{arm} ({k} seed{'s' if k > 1 else ''})")
    if k > 1:
        ax.fill_between(x, lo, hi, color=st["color"], alpha=0.13, lw=0)


def _curves(ax, g: dict[str, list[Run]], key: str, arms: list[str], kind: str = "eval") -> int:
    seeds = 0
    bands = [(a, band(g[a], key, kind)) for a in arms]
    bands = [(a, b) for a, b in bands if b is not None]
    for i, (a, b) in enumerate(bands):
        seeds = max(seeds, b[4])
        # how many arms drawn after this one trace the same curve (tiny budgets, equal configs)
        under = sum(len(c[0]) == len(b[0]) and np.allclose(c[0], b[0]) and np.allclose(c[1], b[1], atol=1e-9)
                    for _, c in bands[i + 1:])
        _curve(ax, a, b, under=under)
    ax.set_xlabel("environment steps")
    ax.grid(alpha=0.3)
    if not bands:
        _no_data(ax, f"no run logged {key!r} ({kind} rows)")
    return seeds


def make_figures(runs: list[Run], out_dir: Path) -> list[str]:
    plt = pyplot()
    files.make_dirs(out_dir)
    scen = main_scenario(runs)
    g = group(runs, scen)
    arms = _algos([r for v in g.values() for r in v])
    budget = max(r.env_steps for v in g.values() for r in v)
    written = []
    for name, key, ylabel, title, ylim in FIGURES:
        fig, ax = plt.subplots(figsize=(7.5, 4.4))
        seeds = _curves(ax, g, key, arms)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_title(f"{title}\n{scen}, budget {budget:,} steps, up to {seeds} seed{'s' if seeds != 1 else ''}; {BAND}", fontsize=8)
        if ylim:
            ax.set_ylim(*ylim)
        _legend(ax, fontsize=7)
        written += save_figure(fig, out_dir, name)
        plt.close(fig)
    written += _scaling_figures(plt, runs, out_dir)
    written += _scaling_arms_figure(plt, runs, out_dir)
    written += _constraint_figures(plt, runs, g, arms, scen, out_dir)
    written += _lagrangian_figure(plt, runs, scen, out_dir)
    return written


def _lagrangian_figure(plt, runs: list[Run], scen: str, out_dir: Path) -> list[str]:
    """The Lagrangian runs' training cost against their limits (dashed) and their multipliers, one
    curve per algorithm and cost limit (the default limit and the sweep's)."""
    groups: dict[tuple[str, float], list[Run]] = {}
    for r in runs:
        lim = r.config.get("algo_config", {}).get("cost_limit")
        if r.scenario == scen and r.updates and lim is not None and (not r.tag or r.tag.startswith("limit")) \
                and any(u.get("lambda") is not None for u in r.updates):
            groups.setdefault((r.algo, float(lim)), []).append(r)
    if not groups:
        return []
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12.5, 4.4))
    cmap = plt.cm.viridis(np.linspace(0.1, 0.85, len(groups)))
    for c, ((algo, lim), rs) in zip(cmap, sorted(groups.items())):
        ls = style(algo)["ls"] if algo == "mappo-lag" else ":"
        label = f"{algo}, limit {lim:g}"
        for axis, key in ((ax, "train_cost"), (bx, "lambda")):
            b = band(rs, key, kind="update")
            if b is None:
                continue
            x, m, lo, hi, k = b
            axis.plot(x, m, color=c, ls=ls, lw=1.5, label=f"{label} ({k} seed{'s' if k > 1 else ''})")
            if k > 1:
                axis.fill_between(x, lo, hi, color=c, alpha=0.13, lw=0)
        ax.axhline(lim * rs[0].num_agents, color=c, ls="--", lw=0.9)
    ax.set_ylabel("training depletion events per episode\n(dashed: the limit, per robot-episode x N)", fontsize=8)
    ax.set_title("The cost the Lagrangian runs reach against their limits", fontsize=9)
    bx.set_ylabel("Lagrange multiplier lambda", fontsize=8)
    bx.set_title("The multiplier over training", fontsize=9)
    for axis in (ax, bx):
        axis.set_xlabel("environment steps")
        axis.xaxis.set_major_formatter(_steps_formatter())  # half-width panels
        axis.ticklabel_format(axis="y", useOffset=False)  # a constant multiplier is 0.001, not "1e-11+1e-3"
        axis.grid(alpha=0.3)
        _legend(axis, fontsize=7)
    fig.suptitle(f"Lagrangian constraint handling, {scen}; {BAND}", fontsize=9)
    written = save_figure(fig, out_dir, "fig_lagrangian")
    plt.close(fig)
    return written


def _scaling_figures(plt, runs: list[Run], out_dir: Path) -> list[str]:
    """Figures 9 and 10: the scaling arm of SEA-MAPPO across fleet sizes."""
    arm = scaling_arm(runs)
    sea = [r for r in runs if arm_of(r) == arm and r.evals]
    sizes = sorted({r.num_agents for r in sea})
    written = []
    for name, key, ylabel, title in [
            ("fig9_returns_by_fleet_size", "return", "episode return (mean over agents)",
             f"SEA-MAPPO ({arm}) returns across fleet sizes (the survival bonus pays per step, so shorter, "
             f"successful episodes earn less)"),
            ("fig10_mean_battery_by_fleet_size", "mean_battery", "mean final battery (fraction of capacity)",
             f"SEA-MAPPO ({arm}) mean fleet battery at episode end across fleet sizes")]:
        fig, ax = plt.subplots(figsize=(7.5, 4.4))
        cmap = plt.cm.viridis(np.linspace(0.1, 0.85, max(len(sizes), 1)))
        for c, marker, ls, n in zip(cmap, "os^Dv", ["-", "--", ":", "-.", "-"], sizes):
            b = band([r for r in sea if r.num_agents == n], key)
            if b is None:
                continue
            x, m, lo, hi, k = b
            ax.plot(x, m, color=c, ls=ls, marker=marker, markevery=max(1, len(x) // 10), ms=4,
                    label=f"N = {n} ({k} seed{'s' if k > 1 else ''})")
            if k > 1:
                ax.fill_between(x, lo, hi, color=c, alpha=0.15, lw=0)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_title(f"{title}\n{BAND}", fontsize=8)
        ax.grid(alpha=0.3)
        _legend(ax, fontsize=7)
        written += save_figure(fig, out_dir, name)
        plt.close(fig)
    return written


def _scaling_arms_figure(plt, runs: list[Run], out_dir: Path) -> list[str]:
    """The arms run at several fleet sizes (``table_scaling_arms``), against N: goal completion at
    the end, training depletions per robot-episode over the whole run, energy per goal reached;
    mean over seeds with 95% bootstrap intervals. Nothing without two such arms."""
    from .rules import scaling_table

    t = scaling_table(runs)
    arms = list(dict.fromkeys(a for a, _ in t.data)) if t is not None else []
    if len(arms) < 2:  # one arm across N is Table 10 and figures 9-10
        return []
    panels = [("goal", "goal completion at the end"), ("whole_run", "training depletions / robot-episode"),
              ("energy_per_goal", "energy per goal reached (batteries)")]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
    sizes = sorted({n for _, n in t.data})
    for i, a in enumerate(arms):
        st, ns = style(a), [n for n in sizes if (a, n) in t.data]
        dx = (i - (len(arms) - 1) / 2) * 0.15  # side by side, not on top of each other
        for ax, (key, label) in zip(axes, panels):
            pts = []
            for n in ns:
                xs = [x for x in t.data[(a, n)][key] if x is not None and np.isfinite(x)]
                if xs:
                    pts.append((n, *bootstrap_mean_ci(xs), len(xs)))
            if not pts:
                continue
            x = np.array([p[0] for p in pts], dtype=float) + dx
            m, lo, hi = (np.array([p[j] for p in pts]) for j in (1, 2, 3))
            ax.errorbar(x, m, yerr=[m - lo, hi - m], color=st["color"], ls=st["ls"], marker=st["marker"], ms=5,
                        mfc="none", capsize=3, lw=1.4, label=f"{a} ({min(p[4] for p in pts)}+ seeds)")
            ax.set_xticks(sizes)
            ax.set_xlabel("fleet size N")
            ax.set_ylabel(label, fontsize=8)
            ax.grid(alpha=0.3)
    fig.suptitle("The arms run at several fleet sizes: end of training and the whole run (mean over seeds, "
                 "error bar = 95% bootstrap CI)", fontsize=9)
    _legend(axes[0], fontsize=7)
    fig.tight_layout()
    written = save_figure(fig, out_dir, "fig_scaling_arms")
    plt.close(fig)
    return written


def _constraint_figures(plt, runs, g, arms, scen, out_dir: Path) -> list[str]:
    """Masking versus Lagrangian: depletions paid while learning and at evaluation; training
    violations over time; the Pareto front of task performance against training depletions."""
    from .tables import converged

    con = [a for a in arms if constraint_arm(g[a])]
    written = []
    if con:
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(12.5, 4.4))
        _curves(ax, g, "cum_depletions", con, kind="update")
        ax.set_ylabel("cumulative depletion events in training (robots lost)", fontsize=8)
        ax.set_title("Depletions paid while learning", fontsize=9)
        _legend(ax, fontsize=7)
        _curves(bx, g, "depletion_rate", con)
        bx.set_ylabel("depletion rate (fraction of the fleet lost per episode)", fontsize=8)
        bx.set_title("Constraint at greedy evaluation", fontsize=9)
        _legend(bx, fontsize=7)
        kinds = constraint_kinds([g[a] for a in con])
        title = kinds[0].upper() + kinds[1:] if "replacement" in kinds else f"Predictive {kinds}"
        fig.suptitle(f"{title} constraints, {scen}; {BAND}", fontsize=9)
        written += save_figure(fig, out_dir, "fig_masking_vs_lagrangian")
        plt.close(fig)
        # constraint violations during training, over time (the training episodes of each update)
        fig, ax = plt.subplots(figsize=(7.5, 4.4))
        _curves(ax, g, "train_depletion_rate", arms, kind="update")
        ax.set_ylabel("training depletion rate (fraction of the fleet lost per episode)", fontsize=8)
        ax.set_title(f"Constraint violations during training (sampling policy, every update), {scen}\n{BAND}", fontsize=8)
        _legend(ax, fontsize=7)
        written += save_figure(fig, out_dir, "fig_training_violations")
        plt.close(fig)
    # Pareto: final goal completion against cumulative training depletions, one point per arm,
    # the Lagrangian cost-limit sweep as a curve
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    xmax = 0.0
    for i, a in enumerate(arms):  # hollow markers, the first arms drawn largest: coinciding arms all show
        xs = [r.cum_depletions for r in g[a]]
        ys = [converged(r, "goal_completion") for r in g[a]]
        xmax = max([xmax, *xs])
        _pareto_point(ax, a, xs, ys, label=f"{a} ({len(xs)} seed{'s' if len(xs) != 1 else ''})",
                      ms=5 + 0.8 * (len(arms) - 1 - i))
    for algo, pts in sweep_points(runs, scen).items():
        xy = [(np.mean([r.cum_depletions for r in rs]), np.mean([converged(r, "goal_completion") for r in rs]))
              for _, rs in pts]
        if len(xy) > 1:
            ax.plot(*zip(*xy), color=style(algo)["color"], lw=1, alpha=0.7,
                    label=f"{algo} cost-limit sweep ({', '.join(f'{lim:g}' for lim, _ in pts)} per robot-episode)")
            for k, ((lim, _), (x, y)) in enumerate(zip(pts, xy)):  # alternate above / below: no overlap
                ax.annotate(f"{lim:g}", (x, y), fontsize=6, xytext=(4, 4 if k % 2 == 0 else -9), textcoords="offset points")
    from .envelope import envelope

    frozen = envelope(runs, scen)
    for algo in sorted({p["algo"] for p in frozen}):  # frozen multipliers: the penalty envelope
        pts = [p for p in frozen if p["algo"] == algo]
        xy = [(np.mean([r.cum_depletions for r in p["runs"]]), p["gc_ci"][0]) for p in pts]
        xmax = max([xmax, *(x for x, _ in xy)])
        ax.plot(*zip(*xy), color=style(algo)["color"], lw=1, ls="--", marker=".", alpha=0.7,
                label=f"{algo}, multiplier frozen (the penalty envelope; lambda "
                      + ", ".join(f"{p['lambda']:g}" for p in pts) + ")")
        for k, (p, (x, y)) in enumerate(zip(pts, xy)):
            ax.annotate(f"{p['lambda']:g}", (x, y), fontsize=6, xytext=(4, -9 if k % 2 == 0 else 4), textcoords="offset points")
    ax.set_xlim(-0.03 * max(xmax, 1.0), 1.08 * max(xmax, 1.0))  # a count: from 0, never a symmetric +-0.04
    if xmax == 0 and arms:  # every arm at 0: say it, so that a column of points at x = 0 is not read as a bug
        ax.text(0.5, 0.02, "no arm lost a robot in training: every point is at 0", ha="center", va="bottom",
                transform=ax.transAxes, fontsize=7, color="0.35")
    ax.set_xlabel("cumulative depletion events in training (robots lost; lower is better)", fontsize=8)
    ax.set_ylabel("goal completion at the end of training (mean of the last 3 evaluations)", fontsize=8)
    ax.set_title(f"Task performance against depletions paid while learning, {scen}\n"
                 f"point = mean over seeds, bars = 95% bootstrap CI", fontsize=8)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # beside the axes: never over a point
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    written += save_figure(fig, out_dir, "fig_pareto")
    plt.close(fig)
    return written


def _pareto_point(ax, arm: str, xs: list[float], ys: list[float], label: str, ms: float = 6) -> None:
    st = style(arm)
    mx, lx, hx = bootstrap_mean_ci(xs)
    my, ly, hy = bootstrap_mean_ci(ys)
    ax.errorbar([mx], [my], xerr=[[mx - lx], [hx - mx]], yerr=[[my - ly], [hy - my]], color=st["color"],
                marker=st["marker"], ms=ms, mfc="none", mew=1.4, capsize=2, lw=1, ls="none", label=label)
