"""The study summary (jfdi._report.summary): headline numbers, confusion matrix and ROC of a
study, with failed scenarios counted and left out of every statistic.

Reference: a plain row-by-row recount of the stored per-scenario table (``helpers.recount``,
AUC by ranks) and ``roc_curve`` of the stored scores. Uses the session's ``base_run`` and
``failing_run`` studies (conftest.py).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
from helpers import check_summary_against_table

import jfdi
from jfdi._registry import FAMILIES


def test_summary_matches_plain_recount(base_run):
    out, summary = base_run
    df = pd.read_parquet(out / "scenarios.parquet")
    assert json.loads((out / "summary.json").read_text()) == summary
    check_summary_against_table(summary, df)
    ok = df["status"] == "ok"
    assert ok.all()
    # Non-trivial: both classes present, some alarms and some misses (k faults are invisible).
    assert 0 < summary["detection_rate"] < 1 and summary["healthy"] > 20
    # The detected flag is "score above the study threshold" (the score is max|R_d|).
    assert (df["detected"] == (df["score"] > summary["threshold"])).all()
    # The ROC in the summary is the ROC of the stored scores.
    faulty = df["fault"] != "none"
    fpr, tpr, _ = jfdi.roc_curve(df["score"][ok & faulty], df["score"][ok & ~faulty])
    np.testing.assert_allclose(summary["roc"]["fpr"], fpr)
    np.testing.assert_allclose(summary["roc"]["tpr"], tpr)
    assert len(summary["roc"]["thresholds"]) == len(fpr)
    # The default detect rule is the energy family's max|R_d|: where the engine wrote the
    # family's columns, its entry repeats the top-level numbers.
    assert summary["detect"] == ["energy"]
    assert list(summary["families"]) == [f for f in FAMILIES if f"score_{f}" in df]
    if "energy" in summary["families"]:
        fam = summary["families"]["energy"]
        for key in ("roc_auc", "false_alarm_rate", "detection_rate", "delay", "by_fault"):
            assert fam[key] == summary[key], key
    # The sensitivity per fault partitions the grid over every fault.
    sens = summary["sensitivity"]
    total = sum(np.asarray(c["n"]) for c in sens["by_fault"].values())
    assert (
        np.array_equal(total, sens["n"])
        and np.sum(sens["n"]) == summary["faulty"] - (df["magnitude"][ok & faulty] == 0).sum()
    )


def test_summarize_excludes_failed_and_handles_all_healthy(base_run):
    """Statistics-level checks on stored rows (no simulation): failed rows are counted and left
    out of every statistic; an all-healthy table gives no AUC and no detection rate."""
    out, _ = base_run
    df = pd.read_parquet(out / "scenarios.parquet")
    study = jfdi.load_study(out / "study.toml")
    model = jfdi.load_model(study.model)
    table = jfdi.isolation_table(model)
    bad = df.copy()
    hit = bad.index[::7]
    bad.loc[hit, "status"] = "non-finite state"
    s = jfdi.summarize(bad, study, model, table)
    assert s["failed"] == len(hit) and s["scenarios"] == len(df)
    check_summary_against_table(s, bad)
    assert s == jfdi.summarize(bad.drop(index=hit).assign(status="ok"), study, model, table) | {
        "scenarios": len(df),
        "failed": len(hit),
    }
    healthy = df[df["fault"] == "none"].reset_index(drop=True)
    s = jfdi.summarize(healthy, study, model, table)
    assert s["roc_auc"] is None and s["detection_rate"] is None and s["faulty"] == 0
    check_summary_against_table(s, healthy)


def test_failed_scenarios_are_counted_and_excluded(failing_run):
    out, summary, _ = failing_run
    df = pd.read_parquet(out / "scenarios.parquet")
    failed = df["status"] != "ok"
    assert 0 < failed.sum() < len(df)
    assert set(df.loc[failed, "status"]) == {"non-finite state"}
    assert (df.loc[failed, "magnitude"] == -0.9999).all()
    assert not df.loc[failed, "detected"].any() and (df.loc[failed, "isolated"] == "").all()
    assert df.loc[failed, "delay"].isna().all()
    assert summary["failed"] == failed.sum() and summary["scenarios"] == len(df)
    assert summary["healthy"] + summary["faulty"] == (~failed).sum()
    assert np.sum(summary["confusion"]["matrix"]) == (~failed).sum()
    check_summary_against_table(summary, df)
    assert summary["roc_auc"] is not None and math.isfinite(summary["roc_auc"])
