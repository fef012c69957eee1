"""The study engine (issue 4): metrics against independent computations, the summary against
a plain recount of the per-scenario table, the ``jfdi run`` / ``jfdi report`` command line and
its outputs, resume after a crash, refusals, bad study files, one compile per study, and
determinism.

Every study here shares one compiled configuration (DC motor, dt = max_step = 10 ms, chunk 16,
seed 11) so the file stays cheap on a 2-core CPU. Subprocesses share a persistent JAX
compilation cache in a temporary folder.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import equinox as eqx
import numpy as np
import pandas as pd
import pytest
import scipy.stats
from hypothesis import given, strategies as st

import jfdi
from jfdi import _cli
from jfdi._study import kernel

# -- shared studies ----------------------------------------------------------------------------

# A long horizon makes a chunk take ~0.1 s, so the crash test can kill the run between chunks;
# compile time does not depend on the horizon (the time loop is a scan).
BASE = """\
name = "test_base"
model = "dc_motor"
t_end = 50.0
dt = 0.01
max_step = 0.01
scenarios = 160
seed = 11
healthy_fraction = 0.5
chunk = 16

[faults]
magnitude = [-0.3, -0.05, 0.05, 0.3]

[noise]
sigma = [0.0, 0.001]

[detector]
calibration = 32
"""
N_BASE, CHUNK = 160, 16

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


def quiet(*args, **kw):
    pass


def _jfdi_command() -> list[str]:
    script = Path(sys.executable).with_name("jfdi")
    return [str(script)] if script.exists() else [sys.executable, "-m", "jfdi._cli"]


JFDI = _jfdi_command()


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = dict(os.environ)
    e["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path_factory.mktemp("jax-cache"))
    e.pop("JAX_PLATFORM_NAME", None)
    return e


def jfdi_cli(*args, env, timeout=300):
    return subprocess.run(
        [*JFDI, *map(str, args)], capture_output=True, text=True, env=env, timeout=timeout
    )


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    d = tmp_path_factory.mktemp("studies")
    (d / "base.toml").write_text(BASE)
    return d


@pytest.fixture(scope="module")
def base_run(studies, tmp_path_factory):
    """The base study, uninterrupted, in this process."""
    out = tmp_path_factory.mktemp("runs") / "base"
    summary = jfdi.run_study(studies / "base.toml", out, log=quiet)
    return out, summary


# -- independent reference computations --------------------------------------------------------


def auc_rank(pos, neg) -> float:
    """Mann–Whitney U / (n_pos n_neg) from mid-ranks (ties get the average rank)."""
    pos, neg = np.asarray(pos, float), np.asarray(neg, float)
    ranks = scipy.stats.rankdata(np.concatenate([pos, neg]))
    n1, n0 = pos.size, neg.size
    return (ranks[:n1].sum() - n1 * (n1 + 1) / 2) / (n1 * n0)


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


# -- 1. metrics ------------------------------------------------------------------------------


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


# -- 2. confusion matrix and summary against plain loops ---------------------------------------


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


def recount(df: pd.DataFrame, labels: list[str]) -> dict:
    """The summary's headline numbers, recounted row by row."""
    mat = {(t, p): 0 for t in labels for p in labels}
    pos, neg, det_h, det_f, iso = [], [], [], [], []
    for row in df.itertuples(index=False):
        if row.status != "ok":
            continue
        faulty = row.fault != "none"
        true = row.true_class if faulty else "none"
        pred = row.isolated if row.detected else "none"
        mat[true, pred] += 1
        (pos if faulty else neg).append(row.score)
        (det_f if faulty else det_h).append(bool(row.detected))
        if faulty and row.detected:
            iso.append(row.fault in row.isolated.split("|"))
    return {
        "matrix": [[mat[t, p] for p in labels] for t in labels],
        "roc_auc": auc_rank(pos, neg) if pos and neg else None,
        "false_alarm_rate": sum(det_h) / len(det_h) if det_h else None,
        "detection_rate": sum(det_f) / len(det_f) if det_f else None,
        "isolation_accuracy": sum(iso) / len(iso) if iso else None,
        "healthy": len(neg),
        "faulty": len(pos),
    }


def check_summary_against_table(summary, df):
    labels = summary["confusion"]["labels"]
    classes = sorted(
        "|".join(sorted(c)) for c in jfdi.isolation_table(jfdi.load_model("dc_motor")).classes
    )
    assert labels == classes + ["unknown", "none"]
    ref = recount(df, labels)
    assert summary["confusion"]["matrix"] == ref["matrix"]
    for key in ("roc_auc", "false_alarm_rate", "detection_rate", "isolation_accuracy"):
        if ref[key] is None:
            assert summary[key] is None, key
        else:
            assert summary[key] == pytest.approx(ref[key], abs=1e-12), key
    assert summary["healthy"] == ref["healthy"] and summary["faulty"] == ref["faulty"]
    assert summary["scenarios"] == len(df)
    assert summary["failed"] == int((df["status"] != "ok").sum())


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


# -- 3. the command line and its outputs ------------------------------------------------------


def check_scenarios_table(df: pd.DataFrame, n: int, study: jfdi.Study):
    assert list(df.columns[: len(COLUMNS)]) == COLUMNS
    assert len(df) == n
    assert df["scenario"].tolist() == list(range(n))
    assert df["scenario"].dtype == np.int64 and df["detected"].dtype == bool
    healthy = df["fault"] == "none"
    assert ((df["kind"] == "none") == healthy).all()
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


# -- 4. resume after a crash ------------------------------------------------------------------


def test_resume_after_kill_gives_uninterrupted_results(studies, env, base_run, tmp_path):
    out = tmp_path / "crashed"
    n_chunks = N_BASE // CHUNK
    proc = subprocess.Popen(
        [*JFDI, "run", str(studies / "base.toml"), "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + 240
        while len(list((out / "chunks").glob("chunk-*.parquet"))) < 2:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "no chunks after 240 s"
            time.sleep(0.003)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    done = sorted((out / "chunks").glob("chunk-*.parquet"))
    assert 2 <= len(done) < n_chunks, "killed too late: make the study's chunks slower"
    # Whatever finished is complete; anything half-written is a dot-file, never a chunk name.
    for f in done:
        assert len(pd.read_parquet(f)) == CHUNK
    for f in (out / "chunks").iterdir():
        assert f in done or f.name.startswith("."), f
    assert (out / ".lock").read_text().strip() == str(proc.pid)  # stale: its process is dead

    p = jfdi_cli("run", studies / "base.toml", "--out", out, env=env)
    assert p.returncode == 0, p.stderr
    assert f"resuming: {len(done)} of {n_chunks} chunks already done" in p.stdout
    assert len(list((out / "chunks").glob("chunk-*.parquet"))) == n_chunks
    ref_dir, ref_summary = base_run
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "scenarios.parquet"),
        pd.read_parquet(ref_dir / "scenarios.parquet"),
        check_exact=True,
    )
    assert json.loads((out / "summary.json").read_text()) == ref_summary
    assert not (out / ".lock").exists()


def test_rerun_of_finished_dir_simulates_nothing(studies, base_run, monkeypatch):
    out, summary = base_run
    before = pd.read_parquet(out / "scenarios.parquet")

    def no_kernel(*a, **kw):
        raise AssertionError("a finished study was simulated again")

    monkeypatch.setattr(kernel, "_kernel", no_kernel)
    lines = []
    assert (
        jfdi.run_study(
            studies / "base.toml", out, log=lambda *a: lines.append(" ".join(map(str, a)))
        )
        == summary
    )
    assert f"resuming: {N_BASE // CHUNK} of {N_BASE // CHUNK} chunks already done" in lines
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "scenarios.parquet"), before, check_exact=True
    )


def test_resume_after_kill_during_calibration(studies, env, tmp_path):
    out = tmp_path / "early"
    proc = subprocess.Popen(
        [*JFDI, "run", str(studies / "base.toml"), "--out", str(out), "--scenarios", "32"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / ".lock").exists():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        time.sleep(0.2)
    finally:
        proc.kill()
        proc.wait()
    if (out / "spec.json").exists():
        pytest.skip("killed after calibration; this test needs a kill during calibration")
    p = jfdi_cli("run", studies / "base.toml", "--out", out, "--scenarios", 32, env=env)
    assert p.returncode == 0, p.stderr


# -- 5. refusals -------------------------------------------------------------------------------


def one_line_error(p) -> str:
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("jfdi: error: ")
    return lines[0]


def test_refuses_a_different_study_and_a_locked_dir(studies, base_run, env, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(base_run[0], out)
    before = {f: f.stat().st_mtime_ns for f in out.rglob("*")}
    other = tmp_path / "other.toml"
    other.write_text(BASE.replace("seed = 11", "seed = 12"))
    err = one_line_error(jfdi_cli("run", other, "--out", out, env=env))
    assert "different study" in err and str(out) in err

    def refused(*argv) -> str:
        assert _cli.main([str(a) for a in argv]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        return line

    # The same study with another scenario count is another study too.
    base = studies / "base.toml"
    assert "different study" in refused("run", base, "--out", out, "--scenarios", 32)
    # A live run holds the lock (this test process stands in for it: an flock on DIR/.lock).
    import fcntl

    fd = os.open(out / ".lock", os.O_CREAT | os.O_RDWR)
    os.write(fd, str(os.getpid()).encode())
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        err = one_line_error(jfdi_cli("run", base, "--out", out, env=env))
        assert "another jfdi run" in err and str(os.getpid()) in err
        assert (out / ".lock").read_text() == str(os.getpid())
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
    (out / ".lock").unlink()
    assert {f: f.stat().st_mtime_ns for f in out.rglob("*")} == before
    # A folder that is not a results folder.
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("mine")
    assert "not a jfdi results folder" in refused("run", base, "--out", junk)
    assert [f.name for f in junk.iterdir()] == ["notes.txt"]


# -- 6. bad study files ------------------------------------------------------------------------

BAD = {
    "unknown top-level key": (BASE + 'colour = "red"\n', "unknown key 'colour'"),
    "unknown key in faults": (
        BASE.replace("[faults]", "[faults]\nmagnitudes = [0.1]"),
        "unknown key 'magnitudes' in [faults]",
    ),
    "unknown key in detector": (
        BASE.replace("[detector]", "[detector]\nthreshhold = 1.0"),
        "unknown key 'threshhold' in [detector]",
    ),
    "unknown parameter": (
        BASE.replace("[faults]", '[faults]\nparameters = ["Ra", "Rx"]'),
        "unknown parameter 'Rx'",
    ),
    "non-positive parameter": (
        BASE.replace("magnitude = [-0.3, -0.05, 0.05, 0.3]", "magnitude = [-1.2]"),
        "non-positive",
    ),
    "non-positive parameter (range)": (
        BASE.replace(
            "magnitude = [-0.3, -0.05, 0.05, 0.3]",
            "magnitude = { low = 0.5, high = 1.0, symmetric = true }",
        ),
        "non-positive",
    ),
    "zero scenarios": (BASE.replace("scenarios = 160", "scenarios = 0"), "scenarios"),
    "negative noise": (
        BASE.replace("sigma = [0.0, 0.001]", "sigma = [0.0, -0.001]"),
        "[noise] sigma",
    ),
    "malformed TOML": (BASE.replace('name = "test_base"', 'name = "test_base'), "malformed TOML"),
    "missing file": (None, "no such study file"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_study_file(case, tmp_path, capsys):
    text, words = BAD[case]
    path = tmp_path / "study.toml"
    if text is not None:
        path.write_text(text)
    out = tmp_path / "out"
    assert _cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert line.startswith("jfdi: error: ") and str(path) in line and words in line, line
    assert not out.exists()


@pytest.mark.parametrize("case", ["unknown key in faults", "malformed TOML"])
def test_bad_study_file_subprocess(case, tmp_path, env):
    path = tmp_path / "study.toml"
    path.write_text(BAD[case][0])
    err = one_line_error(jfdi_cli("run", path, "--out", tmp_path / "out", env=env))
    assert str(path) in err and BAD[case][1] in err
    assert not (tmp_path / "out").exists()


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


# -- 7. one compile per study ------------------------------------------------------------------

# La → 10⁻⁴ La makes the armature stiff (time constant 50 µs) for RK4 at 10 ms: those plants
# blow up. 40 scenarios and 24 calibration runs in chunks of 16: both end with a partial chunk.
FAILING = (
    BASE.replace("scenarios = 160", "scenarios = 40")
    .replace("calibration = 32", "calibration = 24")
    .replace(
        "magnitude = [-0.3, -0.05, 0.05, 0.3]",
        'parameters = ["La"]\nkinds = ["abrupt"]\nmagnitude = [-0.9999, 0.5]',
    )
)


@pytest.fixture(scope="module")
def failing_run(studies, tmp_path_factory):
    """The failing study, with a kernel that counts its traces."""
    traces = []

    def counting(*args):
        traces.append(args[1]["param"].shape)
        return kernel._chunk_kernel(*args)

    (studies / "failing.toml").write_text(FAILING)
    out = tmp_path_factory.mktemp("runs") / "failing"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(kernel, "_kernel", eqx.filter_jit(counting))
        summary = jfdi.run_study(studies / "failing.toml", out, log=quiet)
    return out, summary, traces


def test_one_trace_per_study(failing_run):
    out, summary, traces = failing_run
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["chunks"] == 3 and manifest["chunk_size"] == CHUNK
    # Calibration (16 + 8) and the study (16 + 16 + 8) share one compiled kernel.
    assert traces == [(CHUNK,)]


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


# -- 8. determinism ----------------------------------------------------------------------------


def test_scenario_generation_is_deterministic(studies):
    study = jfdi.load_study(studies / "base.toml")
    model = jfdi.load_model("dc_motor")
    a = jfdi.generate_scenarios(study, model)
    for other in (study, study.replace(chunk=32), study.replace(chunk=0)):
        b = jfdi.generate_scenarios(other, model)
        for field in ("param", "kind", "magnitude", "onset", "t1", "noise", "plant_scale"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert len(a) == N_BASE
    c = jfdi.generate_scenarios(study.replace(seed=12), model)
    assert not np.array_equal(a.onset, c.onset, equal_nan=True)


def test_results_do_not_depend_on_chunk_size(studies, base_run, tmp_path):
    (studies / "chunk32.toml").write_text(BASE.replace("chunk = 16", "chunk = 32"))
    out = tmp_path / "c32"
    summary = jfdi.run_study(studies / "chunk32.toml", out, log=quiet)
    ref_dir, ref = base_run
    assert json.loads((out / "resolved.json").read_text())["threshold"] == ref["threshold"]
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "scenarios.parquet"),
        pd.read_parquet(ref_dir / "scenarios.parquet"),
        check_exact=True,
    )
    assert summary == ref


def test_results_do_not_depend_on_passes(studies, base_run, tmp_path, monkeypatch):
    # On CPU a device runs its lanes in passes of CPU_LANES (256); shrunk here so that a
    # chunk of 24 runs as two passes of 12 (the reference runs each chunk in one pass).
    monkeypatch.setattr(kernel, "CPU_LANES", 12)
    (studies / "chunk24.toml").write_text(BASE.replace("chunk = 16", "chunk = 24"))
    out = tmp_path / "c24"
    summary = jfdi.run_study(studies / "chunk24.toml", out, log=quiet)
    ref_dir, ref = base_run
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "scenarios.parquet"),
        pd.read_parquet(ref_dir / "scenarios.parquet"),
        check_exact=True,
    )
    assert summary == ref


def test_scenario_does_not_depend_on_its_chunk_mates():
    """Lane 0 is the same healthy scenario in both chunks; only its chunk-mates differ
    (healthy, or abrupt faults on b at onsets spread over the horizon)."""
    from jfdi import ScenarioTable

    model = jfdi.load_model("dc_motor")
    study = jfdi.Study(
        name="mates",
        model="dc_motor",
        t_end=1.0,
        dt=0.002,
        max_step=0.001,  # two RK4 substeps per sample
        scenarios=8,
        noise=(0.0,),
        threshold=1.0,
        isolation_thresholds=(1.0, 1.0, 1.0),
    )
    n, b = 8, model.parameter_names.index("b")

    def table(mates_faulty: bool) -> ScenarioTable:
        p = np.where((np.arange(n) > 0) & mates_faulty, b, -1)
        onset = np.where(p >= 0, np.linspace(0.2, 0.8, n), np.nan)
        kind, mag = np.where(p >= 0, 0, -1), np.where(p >= 0, 0.5, 0.0)
        return ScenarioTable(p, kind, mag, onset, onset.copy(), np.zeros(n), np.ones((7, n)))

    runner = kernel.make_runner(study, model, 1.0, n)
    quiet_mates, faulty_mates = runner.run(table(False), 0, n), runner.run(table(True), 0, n)
    for field in ("score", "rd_final", "energy_in", "x_max", "r_max"):
        a, c = getattr(quiet_mates, field), getattr(faulty_mates, field)
        np.testing.assert_array_equal(a[..., 0], c[..., 0], err_msg=field)
