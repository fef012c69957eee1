"""``jfdi detect --study``: the study's detection rule on recorded data — its ``detect``
families, each with its statistic, threshold and healthy spreads as ``jfdi run`` resolves them
(jfdi._recorded.study_rule.StudyRule, jfdi._detect.families.run_family).

References: a numpy two-sided CUSUM of the ARR increments (restarted with the residuals)
over their spreads, written independently of the loop's statistics; the paper rule's
max|R_d| alarm without a study (the same rule).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import friction_rig_detect
from test_detect_recorded import STUDY  # the paper rule with given thresholds

import jfdi


def _cusum_reference(r, spread, drift, restart):
    """max over ARRs of the running two-sided CUSUM of Δr/s (Δr from zero at the first
    sample of each restart window: sample 1 + j·restart), per sample."""
    n, m = r.shape
    prev = np.vstack([np.zeros((1, m)), r[:-1]])
    k = np.arange(n)
    fresh = ((k - 1) % restart == 0) & (k >= 1)
    prev[fresh] = 0.0
    z = (r - prev) / np.asarray(spread)[None, :]
    up = np.zeros(m)
    down = np.zeros(m)
    out = np.empty(n)
    best = 0.0
    for i in range(n):
        up = np.maximum(0.0, up + z[i] - drift)
        down = np.maximum(0.0, down - z[i] - drift)
        best = max(best, float(np.max(np.maximum(up, down))))
        out[i] = best
    return out


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A noisy friction-rig record (friction 1 → 10 at 10 s, σ = 0.01) and detect's result
    with the friction_rig study's rule (a smaller calibration)."""
    d = tmp_path_factory.mktemp("rule")
    det, _ = friction_rig_detect(d, "friction_rig", seed=3)
    return det, d / "out"


def test_friction_rig_alarm_is_the_study_cusum(rig):
    det, _ = rig
    stat = det.families["arr"]["statistic"]
    assert stat["name"] == "cusum" and det.settings["detect"] == ["arr"]
    assert stat["alarm"] is not None and 10.0 <= stat["alarm"] <= 11.5
    assert det.detected and det.alarm == stat["alarm"]
    # The study's isolation: the ARRs' statistics over the family threshold (its joint
    # decision), where the per-ARR max thresholds see nothing at this noise.
    assert "a" in det.pattern and det.isolated == "J|friction"
    assert stat["score"] > stat["threshold"] > 0
    cal = det.calibration["families"]["arr"]
    assert cal["statistic"] == "cusum" and cal["threshold"] == stat["threshold"]
    assert len(cal["spread"]) == len(det.families["arr"]["score"])  # one per ARR


def test_friction_rig_statistic_matches_numpy(rig):
    det, out = rig
    res = pd.read_parquet(out / "residuals.parquet")
    names = list(det.families["arr"]["score"])
    r = res[[f"arr_{a}" for a in names]].to_numpy()
    dt = float(res["t"].iloc[1] - res["t"].iloc[0])
    restart = int(round(det.settings["window"] / dt))
    cal = det.calibration["families"]["arr"]
    ref = _cusum_reference(r, cal["spread"], 0.5, restart)
    np.testing.assert_allclose(res["statistic_arr"].to_numpy(), ref, rtol=1e-9, atol=1e-12)
    first = int(np.argmax(ref > cal["threshold"]))
    assert det.alarm == pytest.approx(float(res["t"].iloc[first]), abs=1e-9)


def test_paper_rule_is_max_rd(tmp_path):
    """The default rule (energy, max): the study's alarm is max|R_d|'s, the same as the
    thresholds given without a study."""
    run = jfdi.run_single(
        jfdi.load_model("dc_motor"), [jfdi.FaultSpec("b", 1.0, 3.5)], t_end=6.0, dt=1e-3, seed=2
    )
    path = tmp_path / "m.csv"
    run.to_csv(path)
    (tmp_path / "s.toml").write_text(STUDY)
    with_study = jfdi.detect("dc_motor", path, study=tmp_path / "s.toml", identify=False)
    given = {"energy": 0.1, "state": [0.02, 0.03, 0.04]}
    without = jfdi.detect("dc_motor", path, thresholds=given, window=0.5, identify=False)
    assert with_study.calibration["method"] == "study"  # nothing calibrated
    assert with_study.families["energy"]["statistic"] == "max"
    for k in ("alarm", "score", "threshold"):
        assert with_study.families["energy"][k] == pytest.approx(without.families["energy"][k])
    assert with_study.alarm == without.alarm is not None
    assert with_study.isolated == without.isolated
    # A given energy threshold replaces the study's, in the rule too.
    high = jfdi.detect(
        "dc_motor", path, study=tmp_path / "s.toml", thresholds={"energy": 1e6}, identify=False
    )
    assert high.families["energy"]["threshold"] == 1e6 and not high.detected


def test_cli_prints_the_rule(tmp_path, capsys, monkeypatch):
    """``jfdi detect --study`` names the rule's family, statistic and alarm (identification,
    tested elsewhere, skipped)."""
    from jfdi._cli import main
    from jfdi._recorded import pipeline

    monkeypatch.setattr(pipeline, "identify_isolated", lambda *a: ({}, {"skipped": "test"}, None))

    run = jfdi.run_single(
        jfdi.load_model("dc_motor"), [jfdi.FaultSpec("b", 1.0, 3.5)], t_end=6.0, dt=1e-3, seed=2
    )
    run.to_csv(tmp_path / "m.csv")
    (tmp_path / "s.toml").write_text(STUDY)
    args = ["detect", "dc_motor", str(tmp_path / "m.csv"), "--out", str(tmp_path / "o")]
    assert main([*args, "--study", str(tmp_path / "s.toml")]) == 0
    det = json.loads((tmp_path / "o" / "detection.json").read_text())
    text = capsys.readouterr().out
    line = next(x for x in text.splitlines() if x.startswith("study rule, energy family (max)"))
    assert "threshold 0.1;" in line and f"alarm at t = {det['alarm']:.6g} s" in line


def test_energy_cusum_rule(tmp_path):
    """A study whose energy statistic is a CUSUM: the energy family's alarm, score and
    threshold are that CUSUM's (the study's threshold, no J), max|R_d|'s J threshold comes
    from the single-run calibration."""
    run = jfdi.run_single(
        jfdi.load_model("dc_motor"), [jfdi.FaultSpec("b", 1.0, 3.5)], t_end=6.0, dt=1e-3, seed=2
    )
    run.to_csv(tmp_path / "m.csv")
    text = STUDY.replace("threshold = 0.1", "threshold = 30.0")
    (tmp_path / "s.toml").write_text(
        text + '[detector.energy]\nstatistic = "cusum"\nspread = [1e-3]\n'
    )
    det = jfdi.detect("dc_motor", tmp_path / "m.csv", study=tmp_path / "s.toml", identify=False)
    e = det.families["energy"]
    assert e["statistic"] == "cusum" and e["threshold"] == 30.0 and e["score"] > 30.0
    assert det.alarm == e["alarm"] and 3.5 <= det.alarm <= 3.6 and det.isolated == "b"
    assert 0 < det.calibration["energy"] < 1.0  # max|R_d|'s, in J
