"""Residual families in the report (jfdi/_report/summary.py, figures.py): each family's
summary entry as if it alone were the detector, the detect rule's score text and threshold,
results from before families existed, and the family figures.

Reference: synthetic per-scenario tables (the store's columns, ``score_f``, ``alarm_f``,
``detected_f``, ``delay_f`` for the families given) recounted with plain numpy (rates, delays)
and ``helpers.auc_rank`` (AUC by mid-ranks). No simulation."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import auc_rank

import jfdi
from jfdi import _validate
from jfdi._detect import families as families_mod
from jfdi._detect.families import FamilySettings
from jfdi._detect.isolation import Isolator
from jfdi._registry import FAMILIES
from jfdi._report import summary as summary_mod
from jfdi._report.figures import study_figures
from jfdi._report.summary import summarize

MODEL = jfdi.load_model("dc_motor")
TABLE = jfdi.isolation_table(MODEL)
THRESHOLDS = {"energy": 0.05, "state": 4.0, "arr": 6.0, "kalman": 5.0}
# How well each family sees each fault (the energy family misses k: power-conserving).
SEEN = {
    "energy": {"k": 0.0, "Re": 0.5},
    "state": {"J": 0.6},
    "arr": {"Le": 0.3, "b": 2.0},
    "kalman": {"Ra": 0.4},
}


def family_frame(
    families=FAMILIES, detect=("energy",), n=600, seed=0, params=MODEL.parameter_names
) -> pd.DataFrame:
    """A synthetic results table: the store's columns, each family in ``families`` with its
    score (in its threshold's units), alarm, detected flag and delay, and the detect rule's
    (``detect``) columns combined as the engine does (OR of alarms, max of score/threshold);
    faults on ``params``, some failed rows, early alarms and a second noise level."""
    rng = np.random.default_rng(seed)
    params = list(params)
    fault = np.where(rng.random(n) < 0.4, "none", rng.choice(params, n))
    faulty = fault != "none"
    magnitude = np.where(faulty, rng.choice([-0.5, -0.2, 0.1, 0.2, 0.5], n), 0.0)
    noise = rng.choice([0.0, 0.01], n)
    onset = np.where(faulty, rng.uniform(2, 6, n), np.nan)
    kind = np.where(faulty, rng.choice(["abrupt", "drift"], n), "none")
    status = np.where(rng.random(n) < 0.03, "non-finite state", "ok")
    cols, ratios, alarms = {}, [], []
    for f in families:
        gain = np.array([SEEN[f].get(p, 1.0) for p in fault])
        # Scores in threshold units: healthy about half a threshold (a few percent above),
        # faults larger with |magnitude|.
        rel = rng.lognormal(np.log(0.5), 0.35, n)
        rel += faulty * gain * np.abs(magnitude) * rng.uniform(0, 6, n)
        score = rel * THRESHOLDS[f]
        detected = (status == "ok") & (score > THRESHOLDS[f])
        # Delays after the onset, an early alarm now and then (a false alarm in a faulty run).
        alarm = np.where(faulty, onset + rng.exponential(0.3, n), rng.uniform(0, 10, n))
        alarm = np.where(faulty & (rng.random(n) < 0.05), onset - 0.5, alarm)
        alarm = np.where(detected, alarm, np.nan)
        score = np.where(status == "ok", score, np.nan)
        cols |= {
            f"score_{f}": score,
            f"alarm_{f}": alarm,
            f"detected_{f}": detected,
            f"delay_{f}": np.where(detected & faulty, alarm - onset, np.nan),
        }
        if f in detect:
            ratios.append(score / THRESHOLDS[f])
            alarms.append(alarm)
    if len(detect) == 1:
        score = cols[f"score_{detect[0]}"]
    else:
        score = np.max(ratios, axis=0)
    alarm = np.fmin.reduce(alarms, axis=0)
    detected = ~np.isnan(alarm)
    # The engine's classes: a rule other than the paper's isolates over the joint patterns
    # (dc_motor runs no ARR family: the state residuals with R_d's alarm).
    joint = ("state", "energy") if detect != ("energy",) and "energy" in detect else ()
    if joint:
        members = Isolator.joint(TABLE, MODEL, joint, False).classes
        classes = {p: "|".join(sorted(c)) for c in members for p in c}
    else:
        classes = {p: "|".join(sorted(TABLE.class_of_parameter(p))) for p in params}
    true_class = np.array([classes.get(p, "") for p in fault], object)
    isolated = np.where(detected, np.where(rng.random(n) < 0.7, true_class, "unknown"), "")
    isolated = np.where(detected & ~faulty, "unknown", isolated)
    correct = detected & faulty & (isolated == true_class)
    df = pd.DataFrame(
        {
            "scenario": np.arange(n),
            "fault": fault,
            "kind": kind,
            "magnitude": magnitude,
            "onset": onset,
            "noise": noise,
            "score": score,
            "detected": detected,
            "delay": np.where(detected & faulty, alarm - onset, np.nan),
            "isolated": isolated.astype(str),
            "status": status,
            "target": np.where(faulty, "parameter", "none"),
            "mode": np.where(faulty, "parameter", "none"),
            "alarm": alarm,
            "early_alarm": detected & faulty & (alarm < onset),
            "true_class": true_class.astype(str),
            "isolation_correct": correct,
            "isolation_exact": correct,
            "process_noise": np.zeros(n),
        }
        | cols
    )
    df["alarm_grid"] = list(np.full((n, 3), np.nan, np.float32))
    return df


def family_study(detect=("energy",), **kw):
    """The paper study resolved with the synthetic thresholds and ``detect``."""
    return jfdi.load_study("paper_dc_motor").replace(
        threshold=THRESHOLDS["energy"],
        detect=tuple(detect),
        state=FamilySettings(statistic="cusum", drift=0.5, threshold=THRESHOLDS["state"]),
        arr=FamilySettings(statistic="mean", window=0.5, threshold=THRESHOLDS["arr"]),
        kalman=FamilySettings(statistic="max", threshold=THRESHOLDS["kalman"]),
        **kw,
    )


def old_frame(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` as results written before families existed (no family columns)."""
    drop = [c for c in df.columns if c.rsplit("_", 1)[-1] in FAMILIES or c == "process_noise"]
    return df.drop(columns=drop)


def recount_family(df: pd.DataFrame, f: str) -> dict:
    """One family's numbers recounted with plain numpy from its own columns: finished rows
    (status ok, finite rule and family scores), rates from ``detected_f``, the AUC of
    ``score_f`` by mid-ranks, delays from ``delay_f`` ≥ 0 of detected faulty rows."""
    ok = (df["status"] == "ok") & np.isfinite(df["score"]) & np.isfinite(df[f"score_{f}"])
    faulty = df["fault"] != "none"
    det, score, delay = df[f"detected_{f}"], df[f"score_{f}"], df[f"delay_{f}"]

    def delays(m):
        d = delay[m & det].to_numpy()
        d = d[np.isfinite(d)]
        return d[d >= 0], int((d < 0).sum())

    d, early = delays(ok & faulty)
    by_fault = {}
    for p in sorted(set(df.loc[ok & faulty, "fault"])):
        m = ok & (df["fault"] == p)
        dp, _ = delays(m)
        by_fault[p] = {
            "n": int(m.sum()),
            "auc": auc_rank(score[m], score[ok & ~faulty]),
            "detection_rate": det[m].mean(),
            "median_delay": float(np.median(dp)) if dp.size else None,
        }
    return {
        "healthy": int((ok & ~faulty).sum()),
        "faulty": int((ok & faulty).sum()),
        "roc_auc": auc_rank(score[ok & faulty], score[ok & ~faulty]),
        "false_alarm_rate": det[ok & ~faulty].mean(),
        "detection_rate": det[ok & faulty].mean(),
        "early_alarms": early,
        "delay": {"median": np.median(d), "p90": np.quantile(d, 0.9), "n": d.size},
        "by_fault": by_fault,
    }


def _close(got, want):
    """``got`` (the summary's JSON values) against ``want`` (a recount), recursively."""
    if isinstance(want, dict):
        for k, v in want.items():
            _close(got[k], v)
    elif want is None:
        assert got is None
    else:
        assert got == pytest.approx(float(want), abs=1e-12)


@pytest.mark.parametrize(
    "families, detect",
    [(("energy",), ("energy",)), (("energy", "state"), ("energy", "state")), (FAMILIES, ("arr",))],
)
def test_each_family_as_if_alone(families, detect):
    df = family_frame(families, detect, seed=len(families))
    study = family_study(detect)
    s = summarize(df, study, MODEL, TABLE)
    assert s["detect"] == list(detect) and list(s["families"]) == list(families)
    for f in families:
        fam, ref = s["families"][f], recount_family(df, f)
        _close(fam, ref)
        settings = study.family(f)
        assert fam["threshold"] == THRESHOLDS[f]
        assert (fam["statistic"], fam["window"], fam["drift"]) == (
            settings.statistic,
            settings.window,
            settings.drift,
        )
        assert fam["score"] == settings.units(f)
        lo, hi = fam["detection_ci95"]
        assert lo <= fam["detection_rate"] <= hi
        lo, hi = fam["false_alarm_ci95"]
        assert lo <= fam["false_alarm_rate"] <= hi
    # Families differ (the energy family misses k), so each entry reads its own columns.
    if "state" in families:
        assert s["families"]["energy"]["by_fault"]["k"]["detection_rate"] < 0.3
        assert s["families"]["state"]["by_fault"]["k"]["detection_rate"] > 0.5


def test_detect_rule_text_threshold_and_numbers():
    """The top-level numbers are the rule's columns; the score text and threshold say which
    rule: the paper's R_d (default), one family's units, or the combined score."""
    default = summarize(family_frame(), family_study(), MODEL, TABLE)
    assert default["score"] == "max over the horizon of |R_d(t)| (J)"
    assert default["threshold"] == THRESHOLDS["energy"] and default["detect"] == ["energy"]
    # The default rule is the energy family: the same numbers twice.
    for k in ("roc_auc", "false_alarm_rate", "detection_rate", "delay", "by_fault"):
        assert default["families"]["energy"][k] == default[k]

    df = family_frame(FAMILIES, ("state",))
    s = summarize(df, family_study(("state",)), MODEL, TABLE)
    assert s["score"] == FamilySettings(statistic="cusum").units("state")
    assert s["threshold"] == THRESHOLDS["state"]
    for k in ("roc_auc", "false_alarm_rate", "detection_rate", "delay"):
        assert s["families"]["state"][k] == s[k]

    mean = family_study(energy=FamilySettings(statistic="mean", window=0.5))
    s = summarize(family_frame(), mean, MODEL, TABLE)
    want = "max |moving mean of ΔR_d/s| (s: healthy spread)"
    assert s["score"] == want and s["threshold"] == THRESHOLDS["energy"]

    detect = ("energy", "arr")
    df = family_frame(FAMILIES, detect)
    s = summarize(df, family_study(detect), MODEL, TABLE)
    assert s["score"] == "max over families (energy, arr) of score_f / threshold_f"
    assert s["threshold"] == 1.0
    ok = (df["status"] == "ok") & np.isfinite(df["score"])
    faulty = df["fault"] != "none"
    assert s["detection_rate"] == pytest.approx(df["detected"][ok & faulty].mean())
    assert s["false_alarm_rate"] == pytest.approx(df["detected"][ok & ~faulty].mean())
    assert s["roc_auc"] == pytest.approx(
        auc_rank(df["score"][ok & faulty], df["score"][ok & ~faulty])
    )
    # OR over the families: the rule detects at least what each family does.
    for f in detect:
        assert s["detection_rate"] >= s["families"][f]["detection_rate"]
    # The sweep is the energy family's (the stored crossings are max|R_d|'s).
    assert s["sweep_family"].startswith("energy")


def test_results_from_before_families():
    """No family columns: the summary has no family entries and is otherwise unchanged."""
    df = family_frame(FAMILIES)
    study = family_study()
    s = summarize(df, study, MODEL, TABLE)
    old = summarize(old_frame(df), study, MODEL, TABLE)
    assert old["families"] == {} and s.pop("families")
    assert old | {"families": None} == s | {"families": None}


def test_sensitivity_by_fault():
    """Per fault: detection probability and count per |magnitude| bin × noise level; the
    counts add up to the grid over every fault."""
    df = family_frame()
    s = summarize(df, family_study(), MODEL, TABLE)["sensitivity"]
    ok = (df["status"] == "ok") & np.isfinite(df["score"])
    bins = [float(b) for b in s["magnitude_bins"]]  # distinct values here: 0.1, 0.2, 0.5
    total = np.zeros_like(np.asarray(s["n"]))
    for p, cell in s["by_fault"].items():
        for i, b in enumerate(bins):
            for j, v in enumerate(s["noise"]):
                m = ok & (df["fault"] == p) & np.isclose(df["magnitude"].abs(), b)
                m &= df["noise"] == v
                assert cell["n"][i][j] == m.sum()
                want = df["detected"][m].mean() if m.any() else None
                _close(cell["detection"][i][j], want)
        total += np.asarray(cell["n"])
    assert total.tolist() == s["n"]


def test_report_reads_family_columns(tmp_path, monkeypatch):
    """`jfdi report` reads the family columns a results file has (and none where it has
    none). The figures are left out here (test_figures_for_families draws them)."""
    import jfdi._report.figures as figures

    monkeypatch.setattr(figures, "study_figures", lambda *a: [])
    study = family_study(("energy", "state"))
    for name, df in (
        ("new", family_frame(("energy", "state"), ("energy", "state"))),
        ("old", old_frame(family_frame(detect=("energy", "state")))),
    ):
        out = tmp_path / name
        out.mkdir()
        df.to_parquet(out / "scenarios.parquet")
        s = jfdi.report(out, study=study, model=MODEL, log=lambda *a: None)
        assert list(s["families"]) == (["energy", "state"] if name == "new" else [])
        assert json.loads((out / "summary.json").read_text()) == s


def test_family_constants_are_defined_once():
    # One definition in the JAX-free registry: the summary and the engine read it.
    from jfdi import _registry

    assert summary_mod.FAMILIES is _registry.FAMILIES is families_mod.FAMILIES
    assert summary_mod.DEFAULT_DETECT is _validate.DEFAULT_DETECT


PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("families", [("energy",), ("energy", "state"), FAMILIES, ()])
def test_figures_for_families(tmp_path, families):
    """Every figure is written, for 1, 2 and 3 families and for results from before families;
    families.png only where there are families to compare."""
    detect = families[:2] or ("energy",)
    # Few faults, so that the four cases stay fast; five for three families (two rows of
    # sensitivity panels, the last row part empty).
    params = ("J", "La", "Ra", "b", "k") if len(families) == 3 else ("Ra", "b", "k")
    df = family_frame(families or ("energy",), detect, n=300, params=params)
    if not families:
        df = old_frame(df)
    else:  # a fault the energy family never detects: its delay bar says "none"
        df.loc[df["fault"] == "k", "detected_energy"] = False
        df.loc[df["fault"] == "k", "delay_energy"] = np.nan
    study = family_study(detect)
    s = summarize(df, study, MODEL, TABLE)
    written = study_figures(tmp_path, df, s, study, MODEL)
    names = {p.name for p in written}
    assert {"roc.png", "confusion.png", "delays.png", "sensitivity.png"} <= names
    assert ("families.png" in names) == bool(families)
    for p in written:
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 10_000
