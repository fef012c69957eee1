"""Detection and isolation statistics as array operations on per-scenario results."""

from __future__ import annotations

import math

import numpy as np


def roc_curve(scores_pos, scores_neg):
    """ROC of the rule "score ≥ threshold" for positives (faulty) vs negatives (healthy).

    **Returns:** ``(fpr, tpr, thresholds)``, thresholds decreasing from +inf; every distinct
    score is a threshold (point i counts the scores ≥ thresholds[i]), ties handled exactly.
    """
    pos = np.asarray(scores_pos, float)
    neg = np.asarray(scores_neg, float)
    allv = np.concatenate([pos, neg])
    lab = np.concatenate([np.ones(pos.size, bool), np.zeros(neg.size, bool)])
    order = np.argsort(-allv, kind="mergesort")
    v, lab = allv[order], lab[order]
    tp = np.cumsum(lab)
    fp = np.cumsum(~lab)
    last = np.r_[np.nonzero(np.diff(v))[0], v.size - 1] if v.size else np.array([], int)
    tpr = np.r_[0.0, tp[last] / max(pos.size, 1)]
    fpr = np.r_[0.0, fp[last] / max(neg.size, 1)]
    thr = np.r_[np.inf, v[last]]
    return fpr, tpr, thr


def roc_auc(scores_pos, scores_neg) -> float:
    """Area under the ROC curve = P(score_pos > score_neg) + ½ P(tie) (Mann–Whitney)."""
    pos = np.asarray(scores_pos, float)
    neg = np.asarray(scores_neg, float)
    if pos.size == 0 or neg.size == 0:
        return math.nan
    fpr, tpr, _ = roc_curve(pos, neg)
    return float(np.trapezoid(tpr, fpr))


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k/n (95 % by default)."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    lo = 0.0 if k == 0 else max(0.0, c - h)
    hi = 1.0 if k == n else min(1.0, c + h)
    return (lo, hi)


def rate(mask) -> dict:
    """``{"rate", "k", "n", "ci95": [lo, hi]}`` of a boolean array."""
    m = np.asarray(mask, bool)
    k, n = int(m.sum()), int(m.size)
    return {"rate": (k / n) if n else math.nan, "k": k, "n": n, "ci95": list(wilson(k, n))}


def threshold_for_far(healthy_scores, target: float) -> float:
    """Smallest threshold whose false-alarm rate ("score > threshold") on the healthy scores
    is at most ``target``."""
    s = np.sort(np.asarray(healthy_scores, float))
    if s.size == 0:
        raise ValueError("no healthy scores to set a threshold from")
    k = int(math.floor(target * s.size))  # alarms allowed
    return float(s[s.size - 1 - k]) if k < s.size else 0.0


def confusion(true_labels, predicted, labels_true, labels_pred):
    """Counts matrix[i, j] = #(true == labels_true[i] and predicted == labels_pred[j])."""
    t = np.asarray(true_labels, object)
    p = np.asarray(predicted, object)
    ti = {v: i for i, v in enumerate(labels_true)}
    pj = {v: j for j, v in enumerate(labels_pred)}
    ii = np.fromiter((ti[v] for v in t), int, t.size)
    jj = np.fromiter((pj[v] for v in p), int, p.size)
    m = np.zeros((len(labels_true), len(labels_pred)), int)
    np.add.at(m, (ii, jj), 1)
    return m
