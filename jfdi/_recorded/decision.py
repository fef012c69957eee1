"""The detection and isolation decision on a replayed record: each family's alarm, score and
threshold (``detection.json``'s ``families``) and the rule without a study (the alarm of the
energy and ARR families; isolation by the state residuals, a sensed model's by its ARRs). A
study's rule is :class:`~jfdi._recorded.study_rule.StudyRule`."""

from __future__ import annotations

import math

import numpy as np

from .replay import model_arrs


def stamp(rec, t_rel: float) -> float | None:
    """The record's time stamp of the sample at ``t_rel`` s after its first (NaN: None)."""
    if not math.isfinite(t_rel):
        return None
    return float(rec.t[int(round(t_rel / rec.dt))])


def _first_over(rec, r, thresholds) -> float | None:
    """The record's time of the first sample where any |r_i| (sample, i) exceeds its
    threshold (``None``: never)."""
    if r.shape[1] == 0:
        return None
    over = np.any(np.abs(r) > np.asarray(thresholds)[None, :], axis=1)
    return float(rec.t[int(np.argmax(over))]) if over.any() else None


def _arr_family(model, rec, arr_max, traj, arr_thr) -> dict:
    """The ARR family: alarm (the first |arr| over its threshold), score (max|arr|) and
    threshold, per ARR."""
    names = model_arrs(model)
    return {
        "alarm": _first_over(rec, traj["arr"], arr_thr),
        "score": {a: float(v) for a, v in zip(names, arr_max, strict=True)},
        "threshold": {a: float(v) for a, v in zip(names, arr_thr, strict=True)},
    }


def family_results(model, rec, summary, traj, thr, iso, arr_max=None, arr_thr=()):
    """Per family that ran (``energy``, ``state``; a sensed model's ``arr``), its alarm (the
    record's time), score and threshold: ``detection.json``'s ``families``."""
    names = model.state_names
    arr = {"arr": _arr_family(model, rec, arr_max, traj, arr_thr)} if rec.sensed else {}
    if rec.sensed and "R_d" not in traj:
        return arr
    state_alarm = _first_over(rec, traj["r"], iso) if names else None
    return {
        "energy": {
            "alarm": stamp(rec, float(summary.alarm)),
            "score": float(summary.score),
            "threshold": float(thr),
        },
        "state": {
            "alarm": state_alarm,
            "score": {s: float(v) for s, v in zip(names, summary.r_max, strict=True)},
            "threshold": {s: float(v) for s, v in zip(names, iso, strict=True)},
        },
    } | arr


def default_alarm(families) -> float | None:
    """The detection alarm without a study rule: the energy family's; a sensed model's, the
    earlier of the energy and the ARR families' (the state family only isolates)."""
    times = [families[f]["alarm"] for f in ("energy", "arr") if f in families]
    times = [t for t in times if t is not None]
    return min(times) if times else None


def default_isolation(model, summary, arr_max, iso, arr_thr):
    """(pattern, isolated class as a set or ``None``) without a study rule: a sensed model's
    ARRs over their thresholds against the ARR signatures, else the state residuals'
    states against the isolation table."""
    from .._detect.isolation import Isolator

    if model.detector_names:
        isolator, names = Isolator.of_arrs(model)
        values, thresholds = np.asarray(arr_max), np.asarray(arr_thr)
    else:
        from .._bondgraph.signatures import isolation_table

        isolator = Isolator.of(isolation_table(model), model.parameter_names)
        names, values, thresholds = model.state_names, np.asarray(summary.r_max), np.asarray(iso)
    cls = int(isolator.classify(values[:, None], thresholds)[0])
    pattern = tuple(s for s, r, v in zip(names, values, thresholds, strict=True) if r > v)
    return pattern, isolator.class_set(cls)
