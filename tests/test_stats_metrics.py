"""Statistics (jfdi._stats.metrics): ROC curve and AUC, Wilson intervals, the threshold for a
false-alarm rate, and the confusion matrix.

References: the AUC as the Mann–Whitney rank statistic (scipy mid-ranks) and as the mean over
all pairs; Wilson's closed form and the score equation it solves (scipy's normal quantile);
the false-alarm rate counted directly; the confusion matrix counted by a plain loop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats
from helpers import auc_rank
from hypothesis import given, strategies as st

import jfdi


def auc_pairs(pos, neg) -> float:
    """Mean over all (positive, negative) pairs of [p > n] + ½ [p == n]."""
    total = 0.0
    for p in pos:
        for n in neg:
            total += 1.0 if p > n else 0.5 if p == n else 0.0
    return total / (len(pos) * len(neg))


def check_roc_shape(fpr, tpr, thr):
    assert fpr.shape == tpr.shape == thr.shape
    assert (fpr[0], tpr[0]) == (0.0, 0.0)
    assert (fpr[-1], tpr[-1]) == (1.0, 1.0)
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0)
    assert thr[0] == np.inf and np.all(np.diff(thr) < 0)


# -- ROC ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_pos,n_neg,levels", [(1, 1, 3), (7, 13, 4), (50, 80, 10), (200, 150, 0)])
def test_roc_auc_matches_rank_statistic(n_pos, n_neg, levels):
    rng = np.random.default_rng(n_pos * 1000 + n_neg)
    if levels:  # few distinct values: many ties, within and across the classes
        pos = rng.integers(0, levels, n_pos) / 2 + 0.5
        neg = rng.integers(0, levels, n_neg) / 2
    else:
        pos, neg = rng.normal(1.0, 1.0, n_pos), rng.normal(0.0, 1.0, n_neg)
    auc = jfdi.roc_auc(pos, neg)
    assert auc == pytest.approx(auc_rank(pos, neg), abs=1e-12)
    assert auc == pytest.approx(auc_pairs(pos, neg), abs=1e-12)
    fpr, tpr, thr = jfdi.roc_curve(pos, neg)
    check_roc_shape(fpr, tpr, thr)
    # Each point counts the scores at or above its threshold (every distinct score is one).
    for f, t, h in zip(fpr[1:], tpr[1:], thr[1:], strict=True):
        assert f == pytest.approx(np.mean(neg >= h)) and t == pytest.approx(np.mean(pos >= h))
    assert set(thr[1:]) == set(np.concatenate([pos, neg]))


def test_roc_auc_extremes():
    assert jfdi.roc_auc([2.0, 3.0], [0.0, 1.0]) == 1.0
    assert jfdi.roc_auc([0.0, 1.0], [2.0, 3.0]) == 0.0
    assert jfdi.roc_auc([1.0, 1.0], [1.0]) == 0.5
    assert math.isnan(jfdi.roc_auc([], [1.0])) and math.isnan(jfdi.roc_auc([1.0], []))


scores = st.lists(
    st.one_of(st.integers(0, 5).map(float), st.floats(-1e3, 1e3, allow_nan=False)),
    min_size=1,
    max_size=25,
)


@given(scores, scores)
def test_roc_auc_property(pos, neg):
    auc = jfdi.roc_auc(pos, neg)
    assert auc == pytest.approx(auc_pairs(pos, neg), abs=1e-12)
    assert auc == pytest.approx(auc_rank(pos, neg), abs=1e-12)
    check_roc_shape(*jfdi.roc_curve(pos, neg))
    # Swapping the classes mirrors the AUC.
    assert jfdi.roc_auc(neg, pos) == pytest.approx(1 - auc, abs=1e-12)


# -- Wilson intervals -------------------------------------------------------------------------

Z95 = scipy.stats.norm.ppf(0.975)


def test_wilson_closed_form():
    lo, hi = jfdi.wilson(0, 10)
    assert lo == 0.0
    assert hi == pytest.approx(Z95**2 / 10 / (1 + Z95**2 / 10), rel=1e-12)
    assert hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = jfdi.wilson(10, 10)
    assert hi == pytest.approx(1.0, abs=1e-15) and lo == pytest.approx(1 - 0.27753, abs=1e-5)
    lo, hi = jfdi.wilson(5, 10)
    assert lo + hi == pytest.approx(1.0) and lo == pytest.approx(0.236593, abs=1e-6)
    assert all(math.isnan(v) for v in jfdi.wilson(0, 0))


@pytest.mark.parametrize("n", [1, 3, 10, 57, 1000])
def test_wilson_bounds_solve_the_score_equation(n):
    """Wilson's bounds p0 are where the score test is at ±z: (p̂ − p0)² = z² p0(1 − p0)/n."""
    for k in range(n + 1) if n < 100 else (0, 1, 17, 500, 999, 1000):
        lo, hi = jfdi.wilson(k, n)
        p = k / n
        # (up to rounding: wilson(n, n) gives hi = 1 - 2e-16, wilson(0, n) lo = 2e-19)
        assert -1e-15 <= lo <= p + 1e-15 and p - 1e-15 <= hi <= 1.0 + 1e-15
        for p0 in (lo, hi):
            assert (p - p0) ** 2 == pytest.approx(Z95**2 * p0 * (1 - p0) / n, abs=1e-12)


# -- thresholds and the confusion matrix ------------------------------------------------------


@pytest.mark.parametrize("ties", [False, True])
@pytest.mark.parametrize("target", [0.0, 0.01, 0.05, 0.1, 0.37, 0.9])
def test_threshold_for_far(target, ties):
    rng = np.random.default_rng(3)
    s = rng.integers(0, 20, 301).astype(float) if ties else rng.exponential(1.0, 301)
    thr = jfdi.threshold_for_far(s, target)
    assert np.mean(s > thr) <= target
    # The smallest such threshold: anything lower raises the false-alarm rate past the target.
    assert np.mean(s > np.nextafter(thr, -np.inf)) > target
    with pytest.raises(ValueError):
        jfdi.threshold_for_far([], target)


def test_confusion_against_loop():
    rng = np.random.default_rng(0)
    lt, lp = ["a", "b|c", "none"], ["a", "b|c", "unknown", "none"]
    true = list(rng.choice(lt, 500))
    pred = list(rng.choice(lp, 500))
    m = jfdi.confusion(true, pred, lt, lp)
    ref = [[0] * len(lp) for _ in lt]
    for t, p in zip(true, pred, strict=True):
        ref[lt.index(t)][lp.index(p)] += 1
    assert m.tolist() == ref
    assert jfdi.confusion([], [], lt, lp).tolist() == [[0] * 4] * 3
