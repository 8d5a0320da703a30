"""Across-seed statistics shared by the figures and the tables.

Standard deviations are population ones (``ddof = 0``), as ``bench/repro/m1_vs_m2.py`` reports them,
so a report of the same runs quotes the numbers of ``bench/results/*.json``.
"""

from __future__ import annotations

import math

import numpy as np


def mean_std(values) -> tuple:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std()), int(v.size)


def smooth(values, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` points (the first points average what there is)."""
    v = np.asarray(values, float)
    if window <= 1 or v.size == 0:
        return v
    c = np.cumsum(np.insert(v, 0, 0.0))
    idx = np.arange(1, v.size + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def across_seeds(curves: list) -> tuple | None:
    """``(steps, mean, std, n)`` of several ``(steps, values)`` curves on :func:`seed_curves`'
    grid; None when no curve has a point."""
    got = seed_curves(curves)
    if got is None:
        return None
    grid, ys = got
    return grid, ys.mean(0), ys.std(0), len(ys)


def seed_curves(curves: list) -> tuple | None:
    """``(steps, ys (seeds, points))``: several ``(steps, values)`` curves on the steps they
    share, the union of their steps between the latest first step and the earliest last one,
    each curve linearly interpolated there (seeds of one config evaluate at the same steps, so
    nothing is interpolated then). None when no curve has a point."""
    curves = [(np.asarray(s, float), np.asarray(v, float)) for s, v in curves if len(s)]
    if not curves:
        return None
    lo, hi = max(s[0] for s, _ in curves), min(s[-1] for s, _ in curves)
    grid = np.unique(np.concatenate([s[(s >= lo) & (s <= hi)] for s, _ in curves]))
    if grid.size == 0:
        grid = np.array([hi])
    return grid, np.stack([np.interp(grid, s, v) for s, v in curves])


def iqm_band(ys, reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> tuple:
    """Per column of ``ys (seeds, points)``: the IQM over seeds and its percentile-bootstrap CI
    (seeds resampled with replacement, the same draws for every point, so a band is a band of
    curves). Seeded, as :func:`stratified_bootstrap_ci`."""
    ys = np.asarray(ys, float)
    n = ys.shape[0]
    cut = int(0.25 * n)
    trimmed = lambda a: np.sort(a, axis=-2)[..., cut : n - cut, :].mean(-2)  # noqa: E731
    idx = np.random.default_rng(seed).integers(0, n, (reps, n))
    boot = trimmed(ys[idx])
    tail = 100 * (1 - confidence) / 2
    lo, hi = np.percentile(boot, [tail, 100 - tail], axis=0)
    return trimmed(ys), lo, hi


def first_reaching(steps, values, threshold: float) -> int | None:
    """Env step of the first evaluation at or above ``threshold`` (None if never)."""
    for s, v in zip(steps, values, strict=True):
        if v is not None and v >= threshold:
            return int(s)
    return None


def median_with_never(firsts: list) -> float | None:
    """Median steps-to-threshold over seeds, a seed that never reached it counting as later than
    any that did (bench/repro/m1_vs_m2.py's rule); None when the median itself is "never"."""
    if not firsts:
        return None
    med = float(np.median([f if f is not None else math.inf for f in firsts]))
    return None if math.isinf(med) or math.isnan(med) else med


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle half of the values, after dropping
    ``floor(n / 4)`` from each end (scipy's ``trim_mean(x, 0.25)``, rliable's IQM). Robust to one
    failed or lucky seed where the mean is not, and less coarse than the median."""
    v = np.sort(np.asarray(values, float).ravel())
    if v.size == 0:
        return math.nan
    cut = int(0.25 * v.size)
    return float(v[cut : v.size - cut].mean())


def stratified_bootstrap_ci(
    scores: dict, statistic=iqm, reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> tuple:
    """Percentile bootstrap CI of ``statistic`` over the runs of several tasks (``{task: per-seed
    values}``), resampling seeds with replacement within each task so every replicate keeps each
    task's share of runs (rliable's stratified bootstrap, Agarwal et al. 2021). One task: a plain
    bootstrap over its seeds. Returns ``(low, high)``; NaN with no runs. Seeded: a report built
    twice quotes the same interval."""
    tasks = [np.asarray(v, float).ravel() for v in scores.values() if len(v)]
    if not tasks:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    stats = np.empty(reps)
    for r in range(reps):
        stats[r] = statistic(np.concatenate([t[rng.integers(0, t.size, t.size)] for t in tasks]))
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(stats, [tail, 100 - tail])
    return float(low), float(high)
