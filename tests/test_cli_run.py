"""``jfdi run`` and ``jfdi report`` (jfdi._cli.study): a study's outputs (per-scenario table,
summary, figures, chunks, resolved study, manifest), the report rebuilt from the chunks alone,
and bad arguments refused with one line.

References: the study file's own ranges for every column, a plain recount of the table for
the summary (``helpers.check_summary_against_table``), and the first run's bytes for the
rebuilt report.
"""

from __future__ import annotations

import io
import json
import math
import shutil

import numpy as np
import pandas as pd
from helpers import CHUNK, check_summary_against_table, jfdi_cli

import jfdi
from jfdi import _cli

COLUMNS = [
    "scenario",
    "fault",
    "kind",
    "magnitude",
    "onset",
    "noise",
    "score",
    "detected",
    "delay",
    "isolated",
    "status",
]


SUMMARY_KEYS = [
    "roc_auc",
    "roc",
    "threshold",
    "false_alarm_rate",
    "detection_rate",
    "isolation_accuracy",
    "confusion",
    "scenarios",
    "failed",
]


def check_scenarios_table(df: pd.DataFrame, n: int, study: jfdi.Study):
    assert list(df.columns[: len(COLUMNS)]) == COLUMNS
    assert len(df) == n
    assert df["scenario"].tolist() == list(range(n))
    assert df["scenario"].dtype == np.int64 and df["detected"].dtype == bool
    healthy = df["fault"] == "none"
    assert ((df["kind"] == "none") == healthy).all()
    assert (df.loc[healthy, "target"] == "none").all() and (df.loc[healthy, "mode"] == "none").all()
    assert set(df.loc[~healthy, "target"]) <= {"parameter", "sensor", "actuator"}
    assert set(df["kind"]) <= {"abrupt", "drift", "none"}
    assert (df.loc[healthy, "magnitude"] == 0).all() and df.loc[healthy, "onset"].isna().all()
    assert df.loc[~healthy, "magnitude"].isin(study.magnitude).all()
    assert df.loc[~healthy, "onset"].notna().all()
    assert set(df.loc[~healthy, "fault"]) <= set(jfdi.load_model(study.model).parameter_names)
    assert df["noise"].isin(study.noise).all()
    det = df["detected"]
    assert df.loc[~det | healthy, "delay"].isna().all()
    d = df[det & ~healthy]
    np.testing.assert_allclose(d["delay"], d["alarm"] - d["onset"])
    assert (df.loc[~det, "isolated"] == "").all() and (df.loc[det, "isolated"] != "").all()
    classes = {
        "|".join(sorted(c)) for c in jfdi.isolation_table(jfdi.load_model(study.model)).classes
    }
    assert set(df.loc[det, "isolated"]) <= classes | {"unknown"}
    for iso in df.loc[det, "isolated"]:
        assert iso == "unknown" or iso.split("|") == sorted(iso.split("|"))
    assert (df["status"] == "ok").all()


def test_cli_run_and_report(studies, env, tmp_path):
    out = tmp_path / "res"
    p = jfdi_cli("run", studies / "base.toml", "--out", out, "--scenarios", 48, env=env)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    study = jfdi.load_study(studies / "base.toml")
    df = pd.read_parquet(out / "scenarios.parquet")
    check_scenarios_table(df, 48, study)
    summary = json.loads((out / "summary.json").read_text())
    for key in SUMMARY_KEYS:
        assert key in summary, key
    assert set(summary["roc"]) >= {"fpr", "tpr", "thresholds"}
    assert set(summary["confusion"]) >= {"labels", "matrix"}
    assert summary["scenarios"] == 48 and summary["failed"] == 0
    check_summary_against_table(summary, df)
    for fig in ("roc.png", "confusion.png", "delays.png"):
        assert (out / "figures" / fig).stat().st_size > 1000
    assert len(list((out / "chunks").glob("chunk-*.parquet"))) == math.ceil(48 / CHUNK)
    resolved = jfdi.load_study(out / "study.toml")
    assert resolved.scenarios == 48 and resolved.threshold == summary["threshold"]
    assert isinstance(resolved.isolation_thresholds, tuple)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["seed"] == 11 and manifest["scenarios"] == 48
    assert {"started", "finished", "versions"} <= set(manifest)
    cache = manifest["compilation_cache"]  # the session's cache (conftest)
    assert cache["enabled"] and cache["hits"] + cache["misses"] > 0
    assert {"startup", "calibration", "compile", "kernel", "report", "total"} <= set(
        manifest["timings"]
    )
    assert not (out / ".lock").exists()

    # `jfdi report` rebuilds summary and figures from the stored chunks alone.
    parquet = (out / "scenarios.parquet").read_bytes()
    (out / "summary.json").unlink()
    (out / "scenarios.parquet").unlink()
    shutil.rmtree(out / "figures")
    p = jfdi_cli("report", out, env=env)
    assert p.returncode == 0, p.stderr
    assert json.loads((out / "summary.json").read_text()) == summary
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "scenarios.parquet"), pd.read_parquet(io.BytesIO(parquet))
    )
    for fig in ("roc.png", "confusion.png", "delays.png"):
        assert (out / "figures" / fig).exists()


def test_bad_arguments(studies, tmp_path, capsys):
    out = tmp_path / "out"
    for argv in (
        ["run", str(studies / "base.toml"), "--out", str(out), "--scenarios", "0"],
        ["run", str(studies / "base.toml"), "--out", str(out), "--scenarios", "-5"],
        ["run", "no_such_builtin_study", "--out", str(out)],
        ["report", str(tmp_path / "nowhere")],
        ["report", str(tmp_path)],
    ):
        assert _cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert not out.exists()
