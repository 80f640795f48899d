"""Honest statistics over seeds: mean +- std, interquartile mean, stratified bootstrap CIs.

The IQM and the stratified bootstrap follow rliable (Agarwal et al. 2021): resample seeds with
replacement *within* each task (stratum), recompute the aggregate, take percentiles. A fixed
random state makes regenerated tables identical.
"""

from __future__ import annotations

import numpy as np

__all__ = ["mean_std", "iqm", "stratified_bootstrap_ci", "bootstrap_mean_ci", "probability_of_improvement",
           "fmt_mean_std", "fmt_ci"]

RANDOM_STATE = 20260508  # fixed: regenerated figures and tables are identical


def mean_std(x) -> tuple[float, float]:
    """(mean, sample std) of the finite values; the std is NaN for one value (no spread is known,
    which is not a spread of 0: ``fmt_mean_std`` then says "1 seed")."""
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], dtype=float)
    if x.size == 0:
        return float("nan"), float("nan")
    return float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else float("nan")


def iqm(x, axis: int | None = None):
    """Mean of the middle 50% (25% trimmed from each end; rliable's definition via scipy); with
    ``axis``, of each row (the bootstrap's resamples at once)."""
    from scipy.stats import trim_mean

    if axis is not None:
        return trim_mean(np.asarray(x, dtype=float), 0.25, axis=axis)
    x = np.asarray(x, dtype=float).ravel()
    return float(trim_mean(x, 0.25)) if x.size else float("nan")


def stratified_bootstrap_ci(scores_by_task: list[np.ndarray], stat=iqm, reps: int = 2000, alpha: float = 0.05,
                            random_state: int = RANDOM_STATE) -> tuple[float, float, float]:
    """(point, low, high): ``stat`` over all tasks' seeds, CI by resampling seeds within each task."""
    rng = np.random.default_rng(random_state)
    tasks = [np.asarray(s, dtype=float) for s in scores_by_task if len(s)]
    if not tasks:
        return float("nan"), float("nan"), float("nan")
    point = stat(np.concatenate(tasks))
    # every resample at once: [reps, seeds of all tasks], each task's seeds drawn within the task
    boots = stat(np.concatenate([t[rng.integers(0, len(t), (reps, len(t)))] for t in tasks], axis=1), axis=1)
    lo, hi = np.percentile(boots, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(point), float(lo), float(hi)


def bootstrap_mean_ci(x, reps: int = 2000, alpha: float = 0.05) -> tuple[float, float, float]:
    """(mean, low, high) of the finite values of ``x``: the 95% bootstrap CI of the mean over seeds."""
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], dtype=float)
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    return stratified_bootstrap_ci([x], stat=np.mean, reps=reps, alpha=alpha)


def probability_of_improvement(x, y, higher_is_better: bool = True, reps: int = 2000, alpha: float = 0.05,
                               random_state: int = RANDOM_STATE) -> tuple[float, float, float]:
    """P(X > Y) over seeds (rliable's probability of improvement: the Mann-Whitney U statistic over
    all seed pairs, ties counting half) with a 95% bootstrap CI, seeds of each arm resampled
    independently. ``higher_is_better=False`` asks P(X < Y) (fewer depletions is better)."""
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], dtype=float)
    y = np.asarray([v for v in y if v is not None and np.isfinite(v)], dtype=float)
    if x.size == 0 or y.size == 0:
        return float("nan"), float("nan"), float("nan")
    if not higher_is_better:
        x, y = -x, -y

    def poi(a, b):
        d = a[:, None] - b[None, :]
        return float(((d > 0) + 0.5 * (d == 0)).mean())

    rng = np.random.default_rng(random_state)
    xs, ys = x[rng.integers(0, x.size, (reps, x.size))], y[rng.integers(0, y.size, (reps, y.size))]
    d = xs[:, :, None] - ys[:, None, :]  # [reps, |x|, |y|]
    boots = ((d > 0) + 0.5 * (d == 0)).mean(axis=(1, 2))
    lo, hi = np.percentile(boots, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return poi(x, y), float(lo), float(hi)


def fmt_mean_std(m: float, s: float, digits: int = 3, pct: bool = False) -> str:
    if not np.isfinite(m):
        return "n/a"
    if not np.isfinite(s):  # a single seed
        return f"{100 * m:.1f} (1 seed)" if pct else f"{m:.{digits}f} (1 seed)"
    if pct:
        return f"{100 * m:.1f} ± {100 * s:.1f}"
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def fmt_ci(p: float, lo: float, hi: float, pct: bool = False) -> str:
    if not np.isfinite(p):
        return "n/a"
    if pct:
        return f"{100 * p:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"
    return f"{p:.3f} [{lo:.3f}, {hi:.3f}]"
