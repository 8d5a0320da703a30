"""Across-seed statistics of the evaluation protocol (valex/report/stats.py): the IQM and the
stratified bootstrap CI, against direct computations."""

import math

import numpy as np
import pytest

from valex.report.stats import iqm, stratified_bootstrap_ci


def test_iqm_drops_a_quarter_from_each_end():
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == 4.5  # mean of 3..6
    assert iqm([100, 1, 2, 3, -50]) == 2.0  # 5 seeds: the middle 3 once each end is cut
    assert iqm([3.0]) == 3.0 and iqm([1, 3]) == 2.0  # fewer than 4: nothing to cut
    assert math.isnan(iqm([]))
    rng = np.random.default_rng(1)
    x = rng.normal(size=101)
    s = np.sort(x)
    assert iqm(x) == pytest.approx(s[25:76].mean())  # scipy.stats.trim_mean(x, 0.25)


def test_the_bootstrap_ci_covers_the_estimate_and_narrows_with_more_seeds():
    rng = np.random.default_rng(2)
    few = {"a": rng.normal(10, 2, 5)}
    many = {"a": rng.normal(10, 2, 200)}
    lo, hi = stratified_bootstrap_ci(few)
    assert lo <= iqm(few["a"]) <= hi
    lo2, hi2 = stratified_bootstrap_ci(many)
    assert lo2 <= 10 <= hi2 and hi2 - lo2 < hi - lo
    assert stratified_bootstrap_ci(few) == (lo, hi)  # seeded: the same interval twice
    assert all(math.isnan(v) for v in stratified_bootstrap_ci({"a": []}))


def test_stratified_resampling_keeps_each_tasks_share_of_runs():
    # Two tasks on very different scales: a plain bootstrap over the pooled runs can draw all of
    # them from one task; a stratified one always draws 3 of each, so the pooled mean stays near
    # the midpoint.
    scores = {"low": [0.0, 0.0, 0.0], "high": [100.0, 100.0, 100.0]}
    lo, hi = stratified_bootstrap_ci(scores, statistic=np.mean, reps=500)
    assert (lo, hi) == (50.0, 50.0)


def test_iqm_band_is_the_iqm_per_point_inside_its_interval():
    from valex.report.stats import iqm_band, seed_curves

    rng = np.random.default_rng(1)
    ys = rng.normal(size=(8, 5)) + np.arange(5)
    mid, lo, hi = iqm_band(ys)
    assert np.allclose(mid, [iqm(ys[:, j]) for j in range(5)])
    assert np.all(lo <= mid) and np.all(mid <= hi) and np.all(hi - lo > 0)
    # One seed: no spread to resample.
    one, lo1, hi1 = iqm_band(ys[:1])
    assert np.allclose(one, ys[0]) and np.allclose(lo1, hi1)
    grid, stacked = seed_curves([([0, 2, 4], [0.0, 2.0, 4.0]), ([1, 2, 3, 5], [1.0, 1.0, 1.0, 1.0])])
    assert grid.tolist() == [1, 2, 3, 4] and stacked.shape == (2, 4)
    assert stacked[0].tolist() == [1.0, 2.0, 3.0, 4.0]
