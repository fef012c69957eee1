"""The results store: per-scenario rows of a chunk, and the chunk files they go to."""

from __future__ import annotations

import io

import numpy as np

from .._detect.isolation import Isolator
from .._scenario.faults import DRIFT, PROFILE_LABELS
from .._simulate.status import STATUS
from .generate import ScenarioTable
from .spec import Study


def chunk_frame(
    study: Study,
    model,
    isolator: Isolator,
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
    p = table.param[lo:hi]
    k = table.kind[lo:hi]
    healthy = p < 0
    fault = np.where(healthy, "none", np.asarray(names, object)[np.maximum(p, 0)])
    kind = np.where(healthy, "none", np.asarray(PROFILE_LABELS, object)[np.maximum(k, 0)])
    status = np.asarray(STATUS, object)[summary.status]
    ok = summary.status == 0
    alarm = summary.alarm
    detected = ok & ~np.isnan(alarm)
    onset = table.onset[lo:hi]
    delay = np.where(detected & ~healthy, alarm - onset, np.nan)
    early = detected & ~healthy & (alarm < onset)  # a false alarm inside a faulty run
    cls = isolator.classify(summary.r_max, iso)
    true_cls = isolator.true_class(p)
    isolated = isolator.label(cls, detected)
    # The classes partition the parameters: the true parameter is in the isolated class
    # exactly when the isolated class is the true class.
    correct = detected & ~healthy & (cls == true_cls)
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
            "drift_end": np.where(k == DRIFT, table.t1[lo:hi], np.nan).astype(float),
            "alarm": alarm.astype(float),
            "early_alarm": early,
            "true_class": isolator.label(true_cls).astype(str),
            "isolation_correct": correct,
            "isolation_exact": correct,
            "energy_in": summary.energy_in.astype(float),
            "rd_final": summary.rd_final.astype(float),
        }
    )
    for i, s in enumerate(model.state_names):
        df[f"r_max_{s}"] = summary.r_max[i].astype(float)
    for i, s in enumerate(model.state_names):
        df[f"x_max_{s}"] = summary.x_max[i].astype(float)
    # float32: its resolution (about 1e-7 relative to the horizon) is far below dt, and it
    # halves the largest column.
    df["alarm_grid"] = list(summary.crossings.T.astype(np.float32))
    return df


def chunk_parquet(
    study: Study, model, isolator: Isolator, table, lo, hi, summary, thr, iso, first=None
):
    """A chunk's rows (:func:`chunk_frame`) as parquet bytes; ``first``: the index of the
    chunk's first scenario where ``table`` holds only the chunk (default: ``lo``)."""
    df = chunk_frame(study, model, isolator, table, lo, hi, summary, thr, iso)
    if first is not None:
        df["scenario"] = np.arange(first, first + hi - lo, dtype=np.int64)
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    return buf.getvalue()
