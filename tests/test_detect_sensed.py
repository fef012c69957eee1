"""``jfdi detect`` on sensed models (detectors; jfdi._replay.sensed): the round trip from
``jfdi simulate``'s CSV of ``dc_motor_sensed`` (R_d, the ARR residuals, the alarm, the
ARR-isolated class, the identified damper), the friction rig's ARR alarm (its energy family
sees nothing), a model whose detectors leave a state undetermined (no energy family), and the
bad-data and threshold errors.

References: the simulation's own columns and alarm (the replay is the same computation); the
fault that generated the data; the ARR signatures of ``jfdi.derive_arrs``.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi._detect.isolation import Isolator

B_FAULT = jfdi.FaultSpec("b", 1.0, 3.5)


@pytest.fixture(scope="module")
def motor(tmp_path_factory):
    """dc_motor_sensed, b 0.5 → 1.0 at 3.5 s, noise-free: the run, its CSV, and detect's
    result with its outputs written."""
    d = tmp_path_factory.mktemp("sensed")
    run = jfdi.run_single(
        jfdi.load_model("dc_motor_sensed"), [B_FAULT], t_end=6.0, dt=1e-3, noise=0.0, seed=1
    )
    path = d / "motor.csv"
    run.to_csv(path)
    det = jfdi.detect("dc_motor_sensed", path, out=d / "out")
    return run, path, det, d / "out"


def test_motor_round_trip(motor):
    run, path, det, out = motor
    data = pd.read_csv(path)
    assert list(data.columns[1:4]) == ["ia", "ie", "w"]
    assert run.detected and det.detected
    assert det.families["energy"]["alarm"] == pytest.approx(run.alarm, abs=1e-12)
    assert det.alarm == pytest.approx(run.alarm, abs=1e-12)
    res = pd.read_parquet(out / "residuals.parquet")
    names = jfdi.derive_arrs("dc_motor_sensed").names
    for c in ["R_d", "r_phi_a", "r_p", "r_phi_e"] + [f"arr_{a}" for a in names]:
        scale = max(1.0, float(np.max(np.abs(data[c]))))
        assert np.max(np.abs(res[c].to_numpy() - data[c].to_numpy())) < 1e-12 * scale, c
    js = json.loads((out / "detection.json").read_text())
    arr = js["families"]["arr"]
    assert set(arr) == {"alarm", "score", "threshold"}
    assert set(arr["score"]) == set(names) == set(arr["threshold"])
    assert arr["alarm"] is not None and abs(arr["alarm"] - 3.5) < 0.01
    # ARR isolation: the class of b is {J, b}, and the pattern is its ARR signature.
    assert det.isolated == "J|b"
    sig = jfdi.derive_arrs("dc_motor_sensed").signatures()
    assert set(det.pattern) == {a for a in names if "b" in sig[a]}
    assert (out / "figures" / "detection.png").stat().st_size > 10_000


def test_motor_identifies_the_readings(motor):
    _, _, det, _ = motor
    best = next(iter(det.estimate.values()))
    assert best.parameter == "b"
    assert best.value == pytest.approx(1.0, rel=1e-6)
    assert abs(best.onset - 3.5) <= 2e-3
    assert best.reduced_cost < 1e-6 < det.estimate["J"].reduced_cost


def test_arr_isolator_matches_signatures():
    iso, names = Isolator.of_arrs(jfdi.load_model("dc_motor_sensed"))
    arrs = jfdi.derive_arrs("dc_motor_sensed")
    assert names == arrs.names and iso.classes == tuple(arrs.classes)
    for c, row in zip(iso.classes, iso.signatures, strict=True):
        p = next(iter(c))
        assert {a for a, on in zip(names, row, strict=True) if on} == {
            a for a, ps in arrs.signatures().items() if p in ps
        }


def test_friction_rig_arr_alarm(tmp_path):
    run = jfdi.run_single(
        jfdi.load_model("friction_rig"),
        [jfdi.FaultSpec("friction", 10.0, 10.0)],
        t_end=20.0,
        dt=0.01,
        noise=0.0,
    )
    path = tmp_path / "rig.csv"
    run.to_csv(path)
    det = jfdi.detect("friction_rig", path, identify=False)
    arr = det.families["arr"]["alarm"]
    assert arr is not None and 10.0 <= arr <= 10.5
    assert det.detected and det.alarm == arr
    assert det.isolated == "J|friction"


def test_undetermined_state_has_only_the_arr_family(tmp_path):
    run = jfdi.run_single(
        jfdi.load_model("three_tank_sensed"),
        [jfdi.FaultSpec("Rout", 4.0, 50.0)],
        t_end=100.0,
        dt=0.1,
        noise=0.0,
    )
    path = tmp_path / "tanks.csv"
    run.to_csv(path)
    det = jfdi.detect("three_tank_sensed", path, out=tmp_path / "out", identify=False)
    assert set(det.families) == {"arr"}
    assert det.alarm is not None and 50.0 <= det.alarm <= 51.0
    assert det.isolated == "C3|Rout"
    res = pd.read_parquet(tmp_path / "out" / "residuals.parquet")
    assert "R_d" not in res and all(f"arr_{a}" in res for a in det.families["arr"]["score"])


def test_sensed_errors(motor, tmp_path, capsys):
    from jfdi._cli import main

    _, path, _, _ = motor
    short = pd.read_csv(path, dtype=str).iloc[:200]
    bad = tmp_path / "bad.csv"
    short.drop(columns=["ie"]).to_csv(bad, index=False)
    out = tmp_path / "o"
    assert main(["detect", "dc_motor_sensed", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no column 'ie'" in err[0] and not out.exists()
    ok = tmp_path / "ok.csv"
    short.to_csv(ok, index=False)
    args = ["detect", "dc_motor_sensed", str(ok), "--out", str(out), "--threshold"]
    assert main([*args, "arr=1,2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs one number or 5 (one per ARR" in err[0]
    assert main(["detect", "dc_motor", str(ok), "--out", str(out), "--threshold", "arr=1"]) == 2
    assert not out.exists()
