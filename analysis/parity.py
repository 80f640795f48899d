"""bf16 against float32 learning parity (issue 11): the same runs in both precisions, compared by
their evaluation curves and final metrics, with 95% bootstrap confidence intervals over seeds.

Runs live in ``<root>/<algo>/<scenario>/seed<S>-<precision>`` (``fleetbench bench parity``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fleetbench.common import files

from .runs import Run, read_runs
from .stats import stratified_bootstrap_ci

PRECISIONS = ("fp32", "bf16")
FINAL = (("goal_completion", "goal completion", True), ("mean_battery", "mean final battery (fraction of capacity)", False),
         ("depletion_rate", "depletion rate (robots lost per robot-episode)", False))
#: Parity holds when bf16's mean is within this of float32's, or inside float32's 95% CI.
TOLERANCE = 0.05


def _final(run: Run, key: str) -> float:
    return float(run.evals[-1][key]) if run.evals else float("nan")


def _auc(run: Run) -> float:
    """Mean greedy goal completion over the run's evaluations (a sample-efficiency summary)."""
    return float(np.mean([e["goal_completion"] for e in run.evals])) if run.evals else float("nan")


def _mean_ci(x: list[float]) -> tuple[float, float, float]:
    return stratified_bootstrap_ci([np.array(x)], stat=np.mean)


def parity_table(runs: list[Run]) -> tuple[list[str], dict]:
    """Markdown lines and the data: per algorithm and precision, mean [95% CI] over seeds."""
    algos = sorted({r.algo for r in runs})
    data, lines = {}, []
    head = ["algorithm", "precision", "seeds", "env steps"] + [lbl for _, lbl, _ in FINAL] + ["mean goal completion over training"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a in algos:
        for p in PRECISIONS:
            rs = [r for r in runs if r.algo == a and r.tag == p]
            if not rs:
                continue
            row = {k: _mean_ci([_final(r, k) for r in rs]) for k, _, _ in FINAL}
            row["auc"] = _mean_ci([_auc(r) for r in rs])
            data[(a, p)] = {**row, "seeds": len(rs), "env_steps": min(r.env_steps for r in rs)}
            cells = [f"{m:.3f} [{lo:.3f}, {hi:.3f}]" for m, lo, hi in (row[k] for k, _, _ in FINAL)]
            m, lo, hi = row["auc"]
            lines.append(f"| {a} | {p} | {len(rs)} | {data[(a, p)]['env_steps']:,} | " + " | ".join(cells)
                         + f" | {m:.3f} [{lo:.3f}, {hi:.3f}] |")
    lines += ["", "Mean over seeds [95% bootstrap CI of the mean, 2,000 resamples]. Final = the last greedy evaluation "
              f"(64 test episodes). Verdict rule: parity holds for a metric when the bf16 mean lies within {TOLERANCE} "
              "of the float32 mean or inside the float32 CI.", ""]
    for a in algos:
        if (a, "fp32") in data and (a, "bf16") in data:
            f, b = data[(a, "fp32")], data[(a, "bf16")]
            verdicts = []
            for k, lbl, _ in FINAL + (("auc", "mean goal completion over training", True),):
                ok = abs(b[k][0] - f[k][0]) <= TOLERANCE or f[k][1] <= b[k][0] <= f[k][2]
                verdicts.append(f"{lbl}: {'parity' if ok else 'differs'} ({b[k][0] - f[k][0]:+.3f})")
            lines.append(f"- **{a}**, bf16 - fp32: " + "; ".join(verdicts))
    return lines, data


def parity_figure(runs: list[Run], out_dir: Path) -> list[str]:
    from .figures import COLORS, pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, (key, label, pct) in zip(axes, FINAL[:2]):
        for a in sorted({r.algo for r in runs}):
            for p, style, marker in (("fp32", "-", "o"), ("bf16", "--", "s")):
                rs = [r for r in runs if r.algo == a and r.tag == p and r.evals]
                if not rs:
                    continue
                n = min(len(r.evals) for r in rs)
                x = np.array([e["env_steps"] for e in rs[0].evals[:n]])
                y = np.array([[e[key] for e in r.evals[:n]] for r in rs])
                cis = np.array([_mean_ci(list(y[:, j])) for j in range(n)])
                scale = 100 if pct else 1
                ax.plot(x, scale * cis[:, 0], ls=style, marker=marker, ms=3, color=COLORS.get(a),
                        label=f"{a} {p} ({len(rs)} seeds)", lw=1.6)
                if len(rs) > 1:
                    ax.fill_between(x, scale * cis[:, 1], scale * cis[:, 2], color=COLORS.get(a), alpha=0.12, lw=0)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label + (" (%)" if pct else ""))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("bf16 vs float32 learning parity (navigation-n7): mean over seeds, 95% bootstrap band", fontsize=9)
    paths = save_figure(fig, out_dir, "parity_bf16_fp32")
    plt.close(fig)
    return paths


def write_parity(root: str | Path, out_dir: str | Path) -> dict:
    """parity.md (the table and verdicts) and the curves figure, from the runs under ``root``."""
    from fleetbench.common import atomic_write_text

    runs = [r for r in read_runs(root) if r.tag in PRECISIONS]
    out_dir = Path(out_dir)
    files.make_dirs(out_dir)
    lines, data = parity_table(runs)
    md = out_dir / "parity_bf16_fp32.md"
    atomic_write_text(md, "# bf16 vs float32 learning parity\n\n" + "\n".join(lines) + "\n")
    return {"table": str(md), "figures": parity_figure(runs, out_dir), "data": data, "lines": lines}
