"""The detection and isolation decision on a replayed record: each family's alarm, score and
threshold (``detection.json``'s ``families``) and the rule without a study (the alarm of the
energy and ARR families; isolation by the state residuals, a sensed model's by its ARRs). A
study's rule is :class:`~jfdi._recorded.study_rule.StudyRule`."""

from __future__ import annotations

import math

import numpy as np

from .._registry import FAMILIES, ISOLATING, REGISTRY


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


def peaks(rec, summary, traj, families) -> dict:
    """Each family's score per component over the record (``families``: those that ran):
    the monitor's statistic (a one-residual alarm family: R_d's), the loop's isolation
    maxima (the isolating family), else max|residual| of its trajectory."""
    out = {}
    for f in families:
        pattern = REGISTRY[f].pattern
        if pattern == "alarm":
            out[f] = np.asarray([float(summary.score)])
        elif pattern == "isolation":
            out[f] = np.asarray(summary.r_max, float).reshape(-1)
        else:
            v = np.asarray(traj[REGISTRY[f].trajectory], float).reshape(rec.n_samples, -1)
            out[f] = np.max(np.abs(v), axis=0)
    return out


def ran(traj) -> tuple[str, ...]:
    """The families whose residuals the replay produced (:data:`FAMILIES` order)."""
    return tuple(f for f in FAMILIES if REGISTRY[f].trajectory in traj)


def family_results(model, rec, summary, traj, thresholds: dict) -> dict:
    """Per family that ran, its alarm (the record's time), score and threshold:
    ``detection.json``'s ``families``. A one-residual family's score and threshold are
    numbers and its alarm the monitor's (R_d's); the others' are per component, and their
    alarm the first sample where a component exceeds its threshold. A family that only a
    study's rule runs (not ``always``) has no threshold here: its score per component, and
    the rule's statistic entry (``StudyRule.apply``)."""
    from .._simulate.families import component_names

    names = ran(traj)
    score = peaks(rec, summary, traj, names)
    out = {}
    for f in names:
        d, thr = REGISTRY[f], thresholds.get(f)
        if thr is None:  # a rule's family without a threshold of its own: its statistic's
            comps = component_names(model, f)
            out[f] = {"score": {c: float(v) for c, v in zip(comps, score[f], strict=True)}}
            continue
        if d.components == "one":
            out[f] = {
                "alarm": stamp(rec, float(summary.alarm)),
                "score": float(score[f][0]),
                "threshold": float(thr),
            }
            continue
        comps = component_names(model, f)
        values = np.asarray(traj[d.trajectory], float).reshape(rec.n_samples, -1)
        out[f] = {
            "alarm": _first_over(rec, values, thr) if comps else None,
            "score": {c: float(v) for c, v in zip(comps, score[f], strict=True)},
            "threshold": {c: float(v) for c, v in zip(comps, thr, strict=True)},
        }
    return out


def default_alarm(families) -> float | None:
    """The detection alarm without a study rule: the earliest of the alarms of the families
    that detect (every family but the isolating one, which only isolates: R_d's, a sensed
    model's ARRs')."""
    from .._detect.rule import earliest_alarm

    return earliest_alarm(
        [e.get("alarm") for f, e in families.items() if REGISTRY[f].pattern != "isolation"]
    )


def default_isolation(model, families: dict):
    """(pattern, isolated class as a set or ``None``) without a study rule: a sensed model's
    ARRs over their thresholds against the ARR signatures, else the state residuals'
    states against the isolation table (``families``: :func:`family_results`)."""
    from .._detect.isolation import Isolator

    if model.detector_names:
        isolator, names = Isolator.of_arrs(model)
        entry = families.get("arr", {"score": {}, "threshold": {}})
    else:
        from .._bondgraph.signatures import isolation_table

        isolator = Isolator.of(isolation_table(model), model.parameter_names)
        names, entry = model.state_names, families[ISOLATING]
    values = np.asarray([entry["score"][n] for n in names], float)
    thresholds = np.asarray([entry["threshold"][n] for n in names], float)
    cls = int(isolator.classify(values[:, None], thresholds)[0])
    pattern = tuple(s for s, r, v in zip(names, values, thresholds, strict=True) if r > v)
    return pattern, isolator.class_set(cls)
