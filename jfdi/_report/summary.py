"""The summary of a study's per-scenario results: detection (ROC, rates), isolation
(accuracy, confusion), delays, breakdowns by fault, kind, noise and magnitude, sensitivity,
the threshold sweep from the stored crossing times, and each available residual family
(``score_f`` columns) as if it alone were the detector."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._detect.grid import grid_factors
from .._detect.isolation import class_label
from .._registry import FAMILIES, REGISTRY
from .._stats.metrics import confusion, rate, roc_auc, roc_curve, threshold_for_far
from .._validate import DEFAULT_DETECT

ROC_POINTS = 400  # the summary's ROC is thinned to about this many points (the parquet has all)


@dataclasses.dataclass
class Columns:
    """The columns every section reads, as numpy arrays (``ok``: the scenario finished with a
    finite score; the engine marks a non-finite one failed, and a row that says "ok" with a
    NaN score, e.g. from an older engine, is not counted as finished either).

    ``Columns.of(df)`` reads the detect rule's ``score``, ``detected`` and ``delay``;
    ``Columns.of(df, family)`` the family's ``score_f``, ``detected_f`` and ``delay_f`` over
    the same finished rows (less any with a non-finite ``score_f``)."""

    df: object
    ok: np.ndarray
    faulty: np.ndarray
    score: np.ndarray
    det: np.ndarray
    noise: np.ndarray
    delay: np.ndarray

    @classmethod
    def of(cls, df, family: str | None = None) -> Columns:
        sfx = "" if family is None else f"_{family}"
        score = df[f"score{sfx}"].to_numpy(float)
        ok = (df["status"] == "ok").to_numpy() & np.isfinite(score)
        if family is not None:  # the rule's finished rows, so every family counts the same
            ok &= np.isfinite(df["score"].to_numpy(float))
        return cls(
            df,
            ok,
            (df["fault"] != "none").to_numpy(),
            score,
            df[f"detected{sfx}"].to_numpy(bool),
            df["noise"].to_numpy(float),
            df[f"delay{sfx}"].to_numpy(float),
        )

    @property
    def neg(self) -> np.ndarray:
        """The scores of the healthy scenarios that finished."""
        return self.score[self.ok & ~self.faulty]


def family_names(df) -> list[str]:
    """The residual families a results table holds (``score_f`` columns), in FAMILIES order
    (none for results written before families existed)."""
    return [f for f in FAMILIES if f"score_{f}" in df.columns]


def family_threshold(study, family: str) -> float | None:
    """A family's resolved threshold (``Study.given_threshold``); None where it was never
    resolved ("auto")."""
    t = study.given_threshold(family)
    try:
        return float(t)
    except (TypeError, ValueError):
        return None


def detect_rule(study) -> tuple[tuple[str, ...], str, float | None]:
    """The study's detect rule: its families, what its score measures and its threshold (a
    combined rule's score is max over families of score_f / threshold_f: threshold 1)."""
    detect = tuple(getattr(study, "detect", DEFAULT_DETECT))
    if len(detect) > 1:
        return detect, f"max over families ({', '.join(detect)}) of score_f / threshold_f", 1.0
    (f,) = detect
    settings = study.family(f)
    if not settings.normalised(f):  # the paper's max|R_d|, worded as it always was
        what = f"max over the horizon of |{REGISTRY[f].symbol}(t)| (J)"
        return detect, what, family_threshold(study, f)
    return detect, settings.units(f), family_threshold(study, f)


def _clean(v):
    """JSON-ready values: numpy to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_clean(x) for x in v.tolist()]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _magnitude_bins(mag: np.ndarray, n: int = 6) -> tuple[np.ndarray, list[str]]:
    """Bin index of each |magnitude| (-1: zero) and the bin labels: the distinct values where
    there are at most ``n``, else ``n`` quantile bins."""
    a = np.abs(mag)
    vals = np.unique(a[a > 0])
    if vals.size <= n:
        idx = np.searchsorted(vals, a)
        return np.where(a > 0, idx, -1), [f"{v:.3g}" for v in vals]
    edges = np.quantile(a[a > 0], np.linspace(0, 1, n + 1))
    idx = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, n - 1)
    return np.where(a > 0, idx, -1), [f"{edges[i]:.3g}–{edges[i + 1]:.3g}" for i in range(n)]


def _detection(c: Columns, study, model) -> dict:
    """Counts, the ROC of the detect rule's score and the rates at its threshold."""
    ok, faulty, score, det = c.ok, c.faulty, c.score, c.det
    pos, neg = score[ok & faulty], c.neg
    detect, text, threshold = detect_rule(study)
    fpr, tpr, thr = roc_curve(pos, neg)
    if fpr.size > ROC_POINTS:  # keep the JSON readable; the parquet has every score
        keep = np.linspace(0, fpr.size - 1, ROC_POINTS).astype(int)
        keep = np.unique(np.r_[keep, fpr.size - 1])
        fpr, tpr, thr = fpr[keep], tpr[keep], thr[keep]
    s: dict = {
        "study": study.name,
        "model": model.name,
        "scenarios": int(len(c.df)),
        "failed": int((~ok).sum()),
        "healthy": int((ok & ~faulty).sum()),
        "faulty": int((ok & faulty).sum()),
        "detect": list(detect),
        "score": text,
        "roc_auc": roc_auc(pos, neg),
        "roc": {"fpr": fpr, "tpr": tpr, "thresholds": thr},
        "threshold": threshold,
        "target_false_alarm": study.target_false_alarm,
    }
    fa = rate(det[ok & ~faulty])
    dr = rate(det[ok & faulty])
    s["false_alarm_rate"], s["false_alarm_ci95"] = fa["rate"], fa["ci95"]
    s["detection_rate"], s["detection_ci95"] = dr["rate"], dr["ci95"]
    s["missed_detection_rate"] = 1 - dr["rate"] if dr["n"] else math.nan
    return s


def _per_fault(df, f, dtype) -> np.ndarray:
    """``f`` of each scenario's ``fault`` value, computed once per distinct value (the
    report's columns are categorical)."""
    col = df["fault"]
    if hasattr(col, "cat"):
        values, inv = np.asarray(col.cat.categories, object), col.cat.codes.to_numpy()
    else:
        values, inv = np.unique(col.to_numpy(object).astype(str), return_inverse=True)
    out = np.asarray([f(str(v)) for v in values], dtype)
    return out[np.asarray(inv).reshape(-1)] if len(col) else np.zeros(0, dtype)


def _count(fault: str) -> int:
    return 0 if fault == "none" else fault.count("+") + 1


def fault_counts(df) -> np.ndarray:
    """Each scenario's number of simultaneous faults (0: healthy) from its ``fault`` column
    (the targets joined by ``+``; names never hold one)."""
    return _per_fault(df, _count, int)


def fault_groups(df) -> np.ndarray:
    """Each scenario's ``fault``, with a scenario of several faults as ``"K faults"`` (the
    breakdowns by fault: one group per count, not one per combination)."""
    return _per_fault(df, lambda v: v if _count(v) <= 1 else f"{_count(v)} faults", object)


def _multi_labels(*labels) -> list[str]:
    """The labels of several-fault hypotheses (``+``) among ``labels``, by size, then name."""
    found = {str(v) for ls in labels for v in ls if "+" in str(v)}
    return sorted(found, key=lambda v: (v.count("+"), v))


def _isolation(c: Columns, model, table, classes=None, channels: bool = False) -> dict:
    """Isolation accuracy and exact-class rate over detected faulty scenarios (the logic only
    runs after an alarm), and the confusion matrices by class and by parameter (hypotheses of
    several faults: their own rows and columns; a scenario of several faults by parameter:
    the row ``K faults``)."""
    df, ok, faulty, det = c.df, c.ok, c.faulty, c.det
    dmask = ok & faulty & det
    ia = rate(df["isolation_correct"].to_numpy(bool)[dmask])
    ex = rate(df["isolation_exact"].to_numpy(bool)[dmask])
    s: dict = {}
    s["isolation_accuracy"], s["isolation_accuracy_ci95"] = ia["rate"], ia["ci95"]
    s["exact_class_rate"], s["exact_class_ci95"] = ex["rate"], ex["ci95"]
    classes = table.classes if classes is None else classes
    true = np.where(faulty, df["true_class"].to_numpy(object), "none")[ok]
    pred = np.where(det, df["isolated"].to_numpy(object), "none")[ok]
    labels = sorted(class_label(cl) for cl in classes) + _multi_labels(true, pred)
    labels += ["unknown", "none"]
    s["confusion"] = {
        "labels": labels,
        "matrix": confusion(true, pred, labels, labels),
        "rows": "true class (none: healthy)",
        "columns": "isolated class",
    }
    params = list(model.parameter_names)
    if channels:  # every fault kind: parameters, sensors, sources
        from .._registry import CHANNEL_TARGETS, target_names

        names = [n for t in CHANNEL_TARGETS for n in target_names(t, model)]
        params += [n for n in names if n not in params]
    counts = sorted(set(fault_counts(df)[ok & faulty]) - {1})
    params += [f"{k} faults" for k in counts]
    true_p = fault_groups(df)[ok]
    s["confusion_by_parameter"] = {
        "rows": params + ["none"],
        "columns": labels,
        "matrix": confusion(true_p, pred, params + ["none"], labels),
    }
    return s


def _by_count(c: Columns) -> dict:
    """Per number of simultaneous faults: count, detection rate, and over the detected ones
    isolation accuracy (every true fault inside the isolated classes) and exact-class rate
    (the isolated classes are the true faults' classes), with Wilson intervals."""
    df, ok, faulty, det = c.df, c.ok, c.faulty, c.det
    counts = fault_counts(df)
    correct = df["isolation_correct"].to_numpy(bool)
    exact = df["isolation_exact"].to_numpy(bool)
    out = {}
    for k in sorted(set(counts[ok & faulty])):
        m = ok & faulty & (counts == k)
        dr, ia, ex = rate(det[m]), rate(correct[m & det]), rate(exact[m & det])
        out[str(k)] = {
            "n": int(m.sum()),
            "detected": int((m & det).sum()),
            "detection_rate": dr["rate"],
            "detection_ci95": dr["ci95"],
            "isolation_accuracy": ia["rate"],
            "isolation_accuracy_ci95": ia["ci95"],
            "exact_class_rate": ex["rate"],
            "exact_class_ci95": ex["ci95"],
            "median_delay": _median_delay(c, m),
        }
    return {"by_count": out}


def _delays(c: Columns) -> dict:
    """Detection delays of detected faulty scenarios; an alarm before the onset is a false
    alarm inside a faulty run: counted, not a delay."""
    d = c.delay[c.ok & c.faulty & c.det]
    d = d[np.isfinite(d)]
    early = int((d < 0).sum())
    d = d[d >= 0]
    delay = {
        "n": int(d.size),
        "median": float(np.median(d)) if d.size else None,
        "p90": float(np.quantile(d, 0.9)) if d.size else None,
        "mean": float(d.mean()) if d.size else None,
    }
    return {"early_alarms": early, "delay": delay}


def _median_delay(c: Columns, m: np.ndarray) -> float | None:
    """The median delay of the detected scenarios in ``m`` (early alarms left out)."""
    d = c.delay[m & c.det]
    d = d[np.isfinite(d) & (d >= 0)]
    return float(np.median(d)) if d.size else None


def _delay_count(c: Columns, m: np.ndarray) -> int:
    """How many delays the median of :func:`_median_delay` is taken over."""
    d = c.delay[m & c.det]
    return int((np.isfinite(d) & (d >= 0)).sum())


def _by(c: Columns, col: str) -> dict:
    """Count, AUC (against every healthy score), detection rate and median delay of the
    finished faulty scenarios by the value of column ``col`` (``fault``: by
    :func:`fault_groups`)."""
    ok, faulty, score, det, neg = c.ok, c.faulty, c.score, c.det, c.neg
    out = {}
    col_v = fault_groups(c.df) if col == "fault" else c.df[col].to_numpy()
    for v in sorted(set(col_v[ok & faulty])):
        m = ok & faulty & (col_v == v)
        out[str(v)] = {
            "n": int(m.sum()),
            "auc": roc_auc(score[m], neg),
            "detection_rate": rate(det[m])["rate"],
            "median_delay": _median_delay(c, m),
            "delays": _delay_count(c, m),
        }
    return out


def _breakdowns(c: Columns, mb: np.ndarray, mlabels: list[str]) -> dict:
    """AUC and detection rate by fault, kind, noise level (with the false-alarm rate) and
    |magnitude| bin."""
    ok, faulty, score, det, noise, neg = c.ok, c.faulty, c.score, c.det, c.noise, c.neg
    s = {"by_fault": _by(c, "fault"), "by_kind": _by(c, "kind"), "by_noise": {}}
    s["by_magnitude"] = {}
    for v in sorted(set(noise[ok])):
        m, h = ok & faulty & (noise == v), ok & ~faulty & (noise == v)
        s["by_noise"][f"{v:g}"] = {
            "n": int(m.sum()),
            "auc": roc_auc(score[m], score[h]),
            "detection_rate": rate(det[m])["rate"],
            "false_alarm_rate": rate(det[h])["rate"],
            "healthy_score_median": float(np.median(score[h])) if h.any() else None,
        }
    for i, lab in enumerate(mlabels):
        m = ok & faulty & (mb == i)
        s["by_magnitude"][lab] = {
            "n": int(m.sum()),
            "auc": roc_auc(score[m], neg),
            "detection_rate": rate(det[m])["rate"],
        }
    return s


def _grid(c: Columns, mask, mb, bins: int, levels) -> tuple[np.ndarray, np.ndarray]:
    """Detection probability (NaN: no scenario) and scenario count over |magnitude| bin ×
    noise level, of the finished faulty scenarios in ``mask``."""
    grid = np.full((bins, len(levels)), np.nan)
    n = np.zeros((bins, len(levels)), int)
    base = mask & c.ok & c.faulty
    for i in range(bins):
        for j, v in enumerate(levels):
            m = base & (mb == i) & (c.noise == v)
            n[i, j] = m.sum()
            if n[i, j]:
                grid[i, j] = c.det[m].mean()
    return grid, n


def _sensitivity(c: Columns, model, mb: np.ndarray, mlabels: list[str]) -> dict:
    """Detection probability over |magnitude| bin × noise level, over every fault and per
    fault (a fault R_d cannot see, the motor's k, would dilute every cell of the first), and
    the smallest |magnitude| bin detected in ≥ 90 % of (at least 5) cases per parameter."""
    ok, faulty, det, noise = c.ok, c.faulty, c.det, c.noise
    levels = sorted(set(noise[ok]))
    grid, n = _grid(c, ok, mb, len(mlabels), levels)
    fault = c.df["fault"].to_numpy(object)
    one = fault_counts(c.df) == 1  # per fault: one-fault scenarios (a magnitude is theirs)
    by_fault = {}
    for p in sorted(set(fault[ok & faulty & one])):
        g, k = _grid(c, fault == p, mb, len(mlabels), levels)
        by_fault[str(p)] = {"detection": g, "n": k}
    mdf = {}
    for p in model.parameter_names:
        best = None
        for i, lab in enumerate(mlabels):
            m = ok & (fault == p) & (mb == i)
            if m.sum() >= 5 and det[m].mean() >= 0.9:
                best = lab
                break
        mdf[p] = best
    sens = {"magnitude_bins": mlabels, "noise": levels, "detection": grid, "n": n}
    return {"sensitivity": sens | {"by_fault": by_fault}, "minimum_detectable_magnitude": mdf}


def _sweep(c: Columns, threshold: float | None, target: float, grid_t: np.ndarray) -> dict:
    """Rates and median delay at each grid threshold (factors of the energy ``threshold``),
    from the stored first-crossing times (no re-simulation), and the threshold that meets the
    ``target`` false-alarm rate."""
    ok, faulty = c.ok, c.faulty
    factors = grid_factors(grid_t.shape[1]) if grid_t.size else np.zeros(0)
    sweep = []
    onset = c.df["onset"].to_numpy(float)
    for g, f in enumerate(factors):
        crossed = ok & ~np.isnan(grid_t[:, g])
        dl = (grid_t[:, g] - onset)[crossed & faulty]
        dl = dl[dl >= 0]  # early alarms are false alarms, not delays (as in "delay")
        sweep.append(
            {
                "threshold": None if threshold is None else float(threshold * f),
                "false_alarm_rate": rate(crossed[ok & ~faulty])["rate"],
                "detection_rate": rate(crossed[ok & faulty])["rate"],
                "median_delay": float(np.median(dl)) if dl.size else None,
            }
        )
    neg = c.neg
    at_target = threshold_for_far(neg, target) if neg.size else None
    return {"sweep": sweep, "threshold_at_target_far": at_target}


def _family(df, study, family: str) -> dict:
    """One residual family as if it alone were the detector: its settings, ROC AUC, rates at
    its own threshold, delays and breakdown by fault."""
    c = Columns.of(df, family)
    settings = study.family(family)
    fa, dr = rate(c.det[c.ok & ~c.faulty]), rate(c.det[c.ok & c.faulty])
    return {
        "statistic": settings.statistic,
        "window": settings.window,
        "drift": settings.drift,
        **(
            {"parameter": settings.parameter, "magnitude": settings.magnitude}
            if settings.parameter
            else {}
        ),
        "score": settings.units(family),
        "threshold": family_threshold(study, family),
        "healthy": int((c.ok & ~c.faulty).sum()),
        "faulty": int((c.ok & c.faulty).sum()),
        "roc_auc": roc_auc(c.score[c.ok & c.faulty], c.neg),
        "false_alarm_rate": fa["rate"],
        "false_alarm_ci95": fa["ci95"],
        "detection_rate": dr["rate"],
        "detection_ci95": dr["ci95"],
        **_delays(c),
        "by_fault": _by(c, "fault"),
    }


def _threshold_method(study, calibration: dict | None) -> dict:
    """How the detect rule's threshold was set (``jfdi._study.calibrate``'s record in
    resolved.json): the method, the threshold's 95 % interval and the false-alarm rate the
    tail fit predicts at it (null for the empirical rule), the fallbacks' warnings and each
    fit (``tail``: {family or "joint": shape, scale, level, exceedances, ...})."""
    cal = calibration or {}
    tail = {
        name: {k: v for k, v in fit.items() if k != "scores"}
        for name, fit in (cal.get("tail") or {}).items()
    }
    return {
        "threshold_method": cal.get("threshold_method", getattr(study, "threshold_method", "auto")),
        "threshold_ci95": cal.get("threshold_ci95"),
        "false_alarm_rate_predicted": cal.get("false_alarm_rate_predicted"),
        "false_alarm_predicted_ci95": cal.get("false_alarm_predicted_ci95"),
        "threshold_warnings": list(cal.get("threshold_warnings") or []),
        "tail": tail,
    }


def summarize(df, study, model, table, grid=None, calibration=None) -> dict:
    """The summary dict of a study's per-scenario results.

    - ``df``: the per-scenario table (``scenarios.parquet`` columns).
    - ``study``, ``model``, ``table``: the resolved study, its model and isolation table.
    - ``grid``: the alarm-grid crossing times as a (scenario, grid) array (default: from
      ``df["alarm_grid"]``).
    - ``calibration``: resolved.json's record of the threshold method (``threshold_method``
      and the tail fits); without it the study's method and no fits.

    The top-level numbers are the detect rule's (``score``, ``detected``, ``delay``);
    ``families`` has each family the table holds (empty for results from before families);
    ``identification``, the estimates' accuracy where the table has them (``[identify]``).
    """
    c = Columns.of(df)
    if grid is not None:
        grid_t = np.asarray(grid)
    else:
        grid_t = np.stack(df["alarm_grid"].to_numpy()) if len(df) else np.zeros((0, 0))
    mb, mlabels = _magnitude_bins(df["magnitude"].to_numpy(float))
    s = _detection(c, study, model)
    s |= _threshold_method(study, calibration)
    s |= _isolation(c, model, table, _fault_classes(study, model, table), study.channel_targets)
    s |= _by_count(c)
    s |= _delays(c)
    s |= _breakdowns(c, mb, mlabels)
    s |= _sensitivity(c, model, mb, mlabels)
    # The stored crossings are the monitor's: max|R_d| around the energy threshold.
    energy_max = getattr(study, "energy", None) is None or study.energy.statistic == "max"
    energy_thr = None if isinstance(study.threshold, str) or not energy_max else study.threshold
    unavailable = _unavailable(model)
    if "energy" not in unavailable:
        s |= _sweep(c, energy_thr, study.target_false_alarm, grid_t)
        s["sweep_family"] = "energy (max|R_d|)"
    else:  # no R_d: the sensors do not determine the states
        s |= {"sweep": [], "threshold_at_target_far": None, "sweep_family": None}
    s |= _by_target_mode(c, study, model, table)
    s["families_unavailable"] = unavailable
    s["families"] = {f: _family(df, study, f) for f in family_names(df)}
    if "estimate_value" in df.columns:  # [identify] enabled
        from .._study.identify import identification_summary

        s["identification"] = identification_summary(df)
    return _clean(s)


def _unavailable(model) -> dict:
    """{family: why it does not run on ``model``} (empty where all run)."""
    from .._simulate.families import family_availability

    return {f: why for f, why in family_availability(model).items() if why is not None}


def _fault_classes(study, model, table):
    """The study's isolation classes (the engine's decision: over every fault kind where the
    study draws sensor or actuator faults, over joint patterns for a detect rule other than
    the paper's; ``None``: the parametric classes)."""
    from .._study.executors import study_isolator

    classes = study_isolator(model, study).classes
    return None if classes == tuple(table.classes) else classes


def _by_target_mode(c: Columns, study=None, model=None, table=None) -> dict:
    """Count, detection rate and median delay (with its number of delays) by fault target
    (parameter, sensor, actuator) and by mode (parameter, bias, gain, stuck, noise, offset),
    over faulty scenarios that finished (results without these columns: every fault a
    parameter). Per target also isolation accuracy and exact-class rate over its detected
    scenarios, its modes apart (``by_mode``: a sensor's and an actuator's stuck are not
    pooled) and, for parameters, the same over the faults the detect rule can see
    (``visible``, with the ``excluded`` ones)."""
    df, ok, faulty = c.df, c.ok, c.faulty
    out: dict = {}
    values = {
        col: df[col].to_numpy(object) if col in df else np.where(faulty, "parameter", "none")
        for col in ("target", "mode")
    }
    for col in ("target", "mode"):
        out[f"by_{col}"] = {
            str(v): _group(c, ok & faulty & (values[col] == v), isolation=col == "target")
            for v in sorted(set(values[col][ok & faulty]))
        }
    for v, entry in out["by_target"].items():
        m = ok & faulty & (values["target"] == v)
        entry["by_mode"] = {
            str(k): _group(c, m & (values["mode"] == k), isolation=True)
            for k in sorted(set(values["mode"][m]))
        }
    param = out["by_target"].get("parameter")
    if param is not None and model is not None:
        blind = rule_blind_parameters(study, model, table)
        seen = ~np.isin(df["fault"].to_numpy(object).astype(str), blind)
        m = ok & faulty & (values["target"] == "parameter") & seen
        param["visible"] = _group(c, m, isolation=True) | {"excluded": blind}
    return out


def _group(c: Columns, m: np.ndarray, isolation: bool) -> dict:
    """Count, detection rate, median delay and its count of delays of the scenarios in ``m``
    (``isolation``: also the isolation accuracy and exact-class rate of the detected ones)."""
    out = {
        "n": int(m.sum()),
        "detection_rate": rate(c.det[m])["rate"],
        "median_delay": _median_delay(c, m),
        "delays": _delay_count(c, m),
    }
    if isolation:
        dm = m & c.det
        ia = rate(c.df["isolation_correct"].to_numpy(bool)[dm])
        ex = rate(c.df["isolation_exact"].to_numpy(bool)[dm])
        out |= {
            "detected": int(dm.sum()),
            "isolation_accuracy": ia["rate"],
            "isolation_accuracy_ci95": ia["ci95"],
            "exact_class_rate": ex["rate"],
            "exact_class_ci95": ex["ci95"],
        }
    return out


def rule_blind_parameters(study, model, table) -> list[str]:
    """The parameters no family of the study's detect rule responds to (sorted), by each
    family's signature: R_d none whose element conserves power (TF, GY moduli), the state
    residuals none outside every state's signature, the ARRs none outside every relation."""
    from .._bondgraph.fault_signatures import family_signature

    seen: set[str] = set()
    for f in getattr(study, "detect", DEFAULT_DETECT):
        sig = family_signature(f, model, table, channels=False)
        seen |= {p for p, hit in sig.parameters.items() if hit}
    return sorted(set(model.parameter_names) - seen)
