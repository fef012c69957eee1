"""The results store: per-scenario rows of a chunk, and the chunk files they go to."""

from __future__ import annotations

import numpy as np

from .._simulate.status import STATUS
from .generate import ScenarioTable
from .spec import Study


def chunk_frame(
    study: Study,
    model,
    table_iso,
    table: ScenarioTable,
    lo: int,
    hi: int,
    summary,
    threshold: float,
    iso: np.ndarray,
):
    """Per-scenario rows of one chunk (see the README for the columns)."""
    import pandas as pd

    names = model.parameter_names
    sig = table_iso.signature_matrix()
    labels = ["|".join(sorted(c)) for c in table_iso.classes]
    p = table.param[lo:hi]
    k = table.kind[lo:hi]
    healthy = p < 0
    fault = np.where(healthy, "none", np.asarray(names, object)[np.maximum(p, 0)])
    kind = np.where(healthy, "none", np.where(k == 1, "drift", "abrupt"))
    status = np.asarray(STATUS, object)[summary.status]
    ok = summary.status == 0
    alarm = summary.alarm
    detected = ok & ~np.isnan(alarm)
    onset = table.onset[lo:hi]
    delay = np.where(detected & ~healthy, alarm - onset, np.nan)
    early = detected & ~healthy & (alarm < onset)  # a false alarm inside a faulty run
    pattern = summary.r_max.T > iso[None, :]  # (lanes, states)
    match = np.all(pattern[:, None, :] == sig[None, :, :], axis=-1)  # (lanes, classes)
    cls = np.where(match.any(axis=1) & pattern.any(axis=1), match.argmax(axis=1), -1)
    lab = np.where(cls >= 0, np.asarray(labels, object)[np.maximum(cls, 0)], "unknown")
    isolated = np.where(detected, lab, "")
    true_cls = np.asarray(
        [
            labels[next(i for i, c in enumerate(table_iso.classes) if f in c)]
            if f != "none"
            else "none"
            for f in fault
        ],
        object,
    )
    correct = np.array(
        [
            d and f != "none" and f in s.split("|")
            for d, f, s in zip(detected, fault, isolated, strict=True)
        ],
        bool,
    )
    df = pd.DataFrame(
        {
            "scenario": np.arange(lo, hi, dtype=np.int64),
            "fault": fault.astype(str),
            "kind": kind.astype(str),
            "magnitude": table.magnitude[lo:hi].astype(float),
            "onset": onset.astype(float),
            "noise": table.noise[lo:hi].astype(float),
            "score": summary.score.astype(float),
            "detected": detected,
            "delay": delay.astype(float),
            "isolated": isolated.astype(str),
            "status": status.astype(str),
            "drift_end": np.where(k == 1, table.t1[lo:hi], np.nan).astype(float),
            "alarm": alarm.astype(float),
            "early_alarm": early,
            "true_class": true_cls.astype(str),
            "isolation_correct": correct,
            "isolation_exact": detected & (isolated == true_cls),
            "energy_in": summary.energy_in.astype(float),
            "rd_final": summary.rd_final.astype(float),
        }
    )
    for i, s in enumerate(model.state_names):
        df[f"r_max_{s}"] = summary.r_max[i].astype(float)
    for i, s in enumerate(model.state_names):
        df[f"x_max_{s}"] = summary.x_max[i].astype(float)
    # float32: crossing times need no more (1 µs at 10 s), and it halves the largest column.
    df["alarm_grid"] = list(summary.crossings.T.astype(np.float32))
    return df
