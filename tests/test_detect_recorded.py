"""``jfdi detect`` and ``jfdi.detect`` / ``jfdi.identify`` on recorded data (jfdi._replay,
jfdi._identify, jfdi._recorded): the round trip from ``jfdi simulate``'s CSV, the
identification of the paper's damper fault, the fit's gradient, the noise estimator, recorded
inputs, and every bad-data case refused with one line and nothing written.

References: the simulation's own alarm, isolated class and R_d column (the replay must be the
same computation); the fault that generated the data (b: 0.5 → 1.0 at 3.5 s); central finite
differences of the fit's cost; synthetic signals of known noise σ.
"""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from helpers import run_cli
from hypothesis import given, strategies as st

import jfdi
from jfdi._identify import fit as F
from jfdi._identify.recorded import window_of
from jfdi._recorded.identification import channel_candidates
from jfdi._replay.noise import difference_sigma, lead_sigma
from jfdi._replay.padding import BUCKET, padded_length
from jfdi._replay.recording import read_recording

T_END, DT = 6.0, 1e-3
FAULT = jfdi.FaultSpec("b", 1.0, 3.5)
# Explicit thresholds (the round trip compares alarms, so both sides use the same ones).
THRESHOLDS = {0.0: (1e-3, 1e-3), 1e-3: (0.1, 0.02)}


@pytest.fixture(scope="module")
def records(model, tmp_path_factory):
    """Noise-free and σ = 1e-3 runs of the paper's damper fault, and their CSV files."""
    d = tmp_path_factory.mktemp("records")
    out = {}
    for sigma, (thr, iso) in THRESHOLDS.items():
        run = jfdi.run_single(
            model,
            [FAULT],
            t_end=T_END,
            dt=DT,
            noise=sigma,
            seed=3,
            threshold=thr,
            iso_thresholds=iso,
        )
        path = d / f"log-{sigma:g}.csv"
        run.to_csv(path)
        out[sigma] = (run, path)
    return out


@pytest.fixture(scope="module")
def detections(model, records, tmp_path_factory):
    """``jfdi.detect`` on both records with the simulation's thresholds, outputs written."""
    out = {}
    for sigma, (_run, path) in records.items():
        thr, iso = THRESHOLDS[sigma]
        folder = tmp_path_factory.mktemp(f"detect-{sigma:g}")
        det = jfdi.detect(model, path, out=folder, thresholds={"energy": thr, "state": iso})
        out[sigma] = (det, folder)
    return out


# -- the round trip ------------------------------------------------------------------------------


@pytest.mark.parametrize("sigma", list(THRESHOLDS))
def test_round_trip_alarm_and_class(records, detections, sigma):
    run, path = records[sigma]
    det, _ = detections[sigma]
    assert run.detected and det.detected
    assert det.alarm == pytest.approx(run.alarm, abs=1e-12)
    assert det.isolated == run.isolated_label() == "b"
    assert det.calibration["method"] == "given"
    # The same computation: the replayed residuals are the simulation's columns.
    csv = pd.read_csv(path)
    rd = det.residuals["R_d"].to_numpy()
    assert np.max(np.abs(rd - csv["R_d"].to_numpy())) <= 1e-9 * np.max(np.abs(rd))
    for s in ("phi_a", "p", "phi_e"):
        r = det.residuals[f"r_{s}"].to_numpy()
        assert np.max(np.abs(r - csv[f"r_{s}"].to_numpy())) <= 1e-12 + 1e-9 * np.max(np.abs(r))
    assert det.ignored_columns == tuple(
        sorted(c for c in csv.columns if c.startswith(("R_d", "r_", "x_H_", "x_true_")))
    )


def test_outputs_written(detections):
    det, folder = detections[1e-3]
    d = json.loads((folder / "detection.json").read_text())
    for key in ("detected", "alarm", "isolated", "families", "estimate", "ignored_columns"):
        assert key in d
    assert {"enabled", "dir", "hits", "misses"} <= set(d["compilation_cache"])
    assert {"startup", "calibration", "replay", "identification", "report", "compile"} <= set(
        d["timings"]
    )
    assert d["timings"]["startup"] is None  # not started by the jfdi command
    assert d["ignored_columns"] == sorted(d["ignored_columns"]) == list(det.ignored_columns)
    assert set(d["families"]) == {"energy", "state"}
    for fam in d["families"].values():
        assert {"alarm", "score", "threshold"} <= set(fam)
    frame = pd.read_parquet(folder / "residuals.parquet")
    assert {"t", "R_d", "r_p", "score", "r_max_p"} <= set(frame.columns)
    assert np.all(np.diff(frame["score"]) >= 0)  # running max
    assert frame["score"].iloc[-1] == pytest.approx(d["families"]["energy"]["score"])
    assert (folder / "figures" / "detection.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_other_formats_same_result(model, records, detections, tmp_path):
    """Parquet and a DataFrame give the CSV's alarm and residuals."""
    run, path = records[1e-3]
    frame = pd.read_csv(path)
    frame.to_parquet(tmp_path / "log.parquet")
    thr, iso = THRESHOLDS[1e-3]
    ref = detections[1e-3][0]
    for data in (tmp_path / "log.parquet", frame):
        det = jfdi.detect(model, data, thresholds={"energy": thr, "state": iso}, identify=False)
        assert det.alarm == ref.alarm and det.isolated == ref.isolated
        np.testing.assert_array_equal(det.residuals["R_d"], ref.residuals["R_d"])


# -- identification ------------------------------------------------------------------------------


def test_identification_noise_free_is_exact(model, detections):
    det, _ = detections[0.0]
    est = det.estimate["b"]
    # The class's parameter and the sensor and actuator faults of the same pattern, b first.
    assert list(det.estimate)[0] == "b"
    assert set(det.estimate) == {"b", *channel_candidates(model, det.pattern)}
    assert est.value == pytest.approx(1.0, rel=1e-8)  # the brief's bound is 1 %
    assert abs(est.onset - 3.5) <= 2 * DT and est.onset_resolution == DT
    assert est.converged and not est.onset_at_edge


def test_identification_with_noise(detections):
    det, _ = detections[1e-3]
    est = det.estimate["b"]
    assert est.value == pytest.approx(1.0, rel=0.05)
    assert abs(est.onset - 3.5) <= 0.05
    # The interval is value ± 1.96 sd, and the error is of the size sd says (not a 95 %
    # check on one seed: this seed's error is 2.4 sd; over seeds 4–8 they are within 1 sd).
    assert est.ci95[1] - est.ci95[0] == pytest.approx(2 * 1.959963984540054 * est.sd)
    assert 0 < est.sd < 1e-3 and abs(est.value - 1.0) < 4 * est.sd
    # σ̂² = cost/(n − p) ≈ 1: the residuals are in units of the estimated noise.
    assert 0.7 < est.reduced_cost < 1.5
    assert est.reduced_cost == pytest.approx(est.cost / (5 * est.samples - 4))


def test_identify_api_orders_candidates_by_cost(model, records):
    """The true parameter fits best; another one of the table (a wrong class) fits worse."""
    _, path = records[1e-3]
    # The default grid and the same window length: the detections' compiled fit (one
    # program per model and window length, whatever the candidates).
    est = jfdi.identify(model, path, ["Ra", "b"], alarm=3.502)
    assert [e.parameter for e in est] == ["b", "Ra"]
    assert est[0].cost < est[1].cost
    assert est[0].value == pytest.approx(1.0, rel=0.05)


@given(n=st.integers(1, 200_000))
def test_fit_windows_share_a_few_lengths(n):
    """A fit window's length in the program: at least its samples, a multiple of BUCKET, at
    most √2 times the samples past the first buckets (two lengths per doubling), and the
    same for every window between two consecutive lengths."""
    size = padded_length(n)
    assert size >= n and size % BUCKET == 0
    assert size <= max(2 * BUCKET, 1.5 * n)
    assert padded_length(size) == size and padded_length(size + 1) > size


def test_two_logs_of_one_rig_share_a_fit_length():
    # docs/detect.md's b log and rig_log.ipynb's J log of the 6 s motor record: windows of
    # 3 060 and 3 560 samples (alarms half a second apart) compile one fit.
    assert padded_length(3060) == padded_length(3560) == 4096
    assert len({padded_length(n) for n in range(600, 6001)}) == 8  # (with BUCKET alone: 43)


def test_fit_jacobian_matches_finite_differences(model, records):
    _, path = records[1e-3]
    rec = read_recording(model, path)
    w = window_of(model, rec, 3450, 3560, lead_sigma(rec.channels))
    index, onset = jnp.asarray(model.parameter_names.index("b")), jnp.asarray(0.05)
    y = F.start(w).at[0].set(1.7)
    # The fit's one pass: forward mode through the plant, every column with the residuals;
    # one compiled function gives the residuals for the differences too.
    ev = eqx.filter_jit(F.evaluate)
    r, jac, pred = (np.asarray(a) for a in ev(w, index, onset, y))
    assert np.all(np.isfinite(jac)) and np.max(np.abs(jac[:, 0])) > 1.0  # a column that moves
    assert r.shape == (pred.size,) and jac.shape == (pred.size, y.shape[0])
    for j in range(y.shape[0]):
        h = 1e-6 * max(1.0, abs(float(y[j])))
        up, down = ev(w, index, onset, y.at[j].add(h))[0], ev(w, index, onset, y.at[j].add(-h))[0]
        fd = (np.asarray(up) - np.asarray(down)) / (2 * h)
        scale = np.max(np.abs(jac[:, j]))
        np.testing.assert_allclose(jac[:, j], fd, rtol=1e-5, atol=1e-6 * scale)


def _scans(jaxpr) -> int:
    """The scans in a jaxpr and every jaxpr nested in its equations."""
    n = 0
    for eqn in jaxpr.eqns:
        n += eqn.primitive.name == "scan"
        for v in eqn.params.values():
            for sub in v if isinstance(v, tuple | list) else (v,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    n += _scans(inner)
    return n


def test_the_fit_steps_through_one_pass_of_the_plant(model, records):
    # Start, steps and the Gauss–Newton polish are one loop around one forward pass: the
    # program holds the window's scan once (before: five copies, each compiled apart).
    _, path = records[1e-3]
    rec = read_recording(model, path)
    w = window_of(model, rec, 3450, 3560, lead_sigma(rec.channels))
    lanes = 3
    index = jnp.full((lanes,), model.parameter_names.index("b"))
    onset = jnp.full((lanes,), 0.05)
    y0 = jnp.tile(F.start(w), (lanes, 1))
    jaxpr = jax.make_jaxpr(lambda i, o, y: F._fit_loop(w, i, o, y, 4))(index, onset, y0)
    assert _scans(jaxpr.jaxpr) == 1
    fit = F.fit_lanes(w, index, onset, y0, 4)
    assert np.all(np.asarray(fit.steps) <= 4) and np.all(np.isfinite(np.asarray(fit.cost)))
    # The Gauss–Newton polish leaves a point where the cost's gradient 2·Jᵀr vanishes.
    r, jac, _ = F.evaluate(w, index[0], onset[0], fit.y[0])
    assert float(jnp.sum(r**2)) == pytest.approx(float(fit.cost[0]), rel=1e-12)
    g = 2 * jac.T @ r
    assert float(jnp.max(jnp.abs(g))) < 1e-6 * float(fit.cost[0])


# -- the noise estimator -------------------------------------------------------------------------


def test_noise_estimator_on_known_noise():
    rng = np.random.default_rng(0)
    t = np.arange(2000) * 1e-3
    smooth = np.stack([5 * np.sin(2 * np.pi * t) + t, 8 * (1 - np.exp(-t / 0.5)), 0 * t + 3])
    sigma = np.array([1e-3, 3e-3, 1e-2])
    noisy = smooth + sigma[:, None] * rng.standard_normal(smooth.shape)
    assert np.allclose(difference_sigma(noisy), sigma, rtol=0.1)
    assert np.all(difference_sigma(smooth) == 0)  # noise-free: at the rounding level
    spiky = noisy.copy()
    spiky[:, ::400] += 1.0  # a few outliers (0.25 %) of 100–1000 σ
    assert np.allclose(difference_sigma(spiky), sigma, rtol=0.15)


def test_noise_estimator_does_not_read_a_fast_transient_as_noise():
    # A noise-free record of a 44 ms exponential at 2 ms (the harness's round-trip model):
    # the fourth differences alone read its curvature as σ = 2.5e-8, and detect calibrated
    # noisy runs from a fitted initial state that alarmed at the record's second sample.
    t = np.arange(100) * 2e-3
    v = 0.2188 * (1 - np.exp(-t / 0.0444))
    assert difference_sigma(v[None, :])[0] == 0
    # On white noise the smaller of the two orders' estimates is as good as the fourth
    # order's alone (by hand: the MAD of its differences), in bias and in spread.
    rng = np.random.default_rng(1)
    noise = rng.standard_normal((400, 200))
    est = difference_sigma(noise)
    d4 = np.stack([np.convolve(r, [1, -4, 6, -4, 1], mode="valid") / np.sqrt(70) for r in noise])
    mad4 = 1.4826 * np.median(np.abs(d4 - np.median(d4, axis=1, keepdims=True)), axis=1)
    assert np.mean(est) == pytest.approx(1.0, abs=0.03)
    assert np.std(est) <= 1.05 * np.std(mad4)


def test_detect_without_thresholds_calibrates_at_the_estimated_noise(detections, records, model):
    """No thresholds given: the record's noise is estimated (σ = 1e-3 on every channel) and
    healthy simulations at it give thresholds that still detect the fault and isolate b."""
    _, path = records[1e-3]
    det = jfdi.detect(model, path, identify=False)
    assert det.calibration["method"] == "calibrated"
    assert np.allclose(list(det.noise["sigma"].values()), 1e-3, rtol=0.15)
    assert det.detected and det.isolated == "b" and abs(det.alarm - 3.5) < 0.01
    assert det.families["energy"]["threshold"] > 1e-3  # above the noise-free floor


# -- recorded inputs -----------------------------------------------------------------------------


def test_recorded_input_overrides_the_model_signal(model, tmp_path):
    """The damper fault on a plant driven at Va = 11 V (the model says 12 V): with its u_Va
    column the residuals stay quiet until the fault, and the identification (which plays
    the recorded input) is exact; without it the model's 12 V breaks the energy balance
    from the start."""
    plant = eqx.tree_at(lambda m: m.sources.value, model, model.sources.value.at[0].set(11.0))
    run = jfdi.run_single(plant, [FAULT], t_end=T_END, dt=DT, threshold=1e-3, iso_thresholds=1e-3)
    path = tmp_path / "va11.csv"
    run.to_csv(path)
    given = {"energy": 1e-3, "state": 1e-3}
    det = jfdi.detect(model, path, thresholds=given)
    assert det.inputs == {"Va": "recorded", "Ve": "model"}
    assert det.alarm == pytest.approx(run.alarm) and det.isolated == "b"
    est = det.estimate["b"]
    assert est.value == pytest.approx(1.0, rel=1e-8) and abs(est.onset - 3.5) <= DT
    frame = pd.read_csv(path).drop(columns=["u_Va"])
    det = jfdi.detect(model, frame, thresholds=given, identify=False)
    assert det.alarm < 0.1 and det.inputs == {"Va": "model", "Ve": "model"}


# -- bad data ------------------------------------------------------------------------------------


def _bad(frame: pd.DataFrame, case: str) -> pd.DataFrame:
    f = frame.astype(object)
    if case == "missing_channel":
        return f.drop(columns=["y_Ve"])
    if case == "missing_t":
        return f.drop(columns=["t"])
    if case == "nan":
        f.loc[40, "p"] = "nan"
    elif case == "empty_cell":
        f.loc[40, "p"] = ""
    elif case == "non_numeric":
        f.loc[40, "phi_a"] = "12V"
    elif case == "non_uniform_t":
        f.loc[40, "t"] = repr(float(f.loc[40, "t"]) + 0.3 * DT)
    elif case == "non_increasing_t":
        f.loc[40, "t"] = f.loc[38, "t"]
    return f


BAD = {
    "missing_channel": "no column 'y_Ve'",
    "missing_t": "no column 't'",
    "nan": "column 'p', row 41 (line 42): missing value",
    "empty_cell": "column 'p', row 41 (line 42): missing value",
    "non_numeric": "column 'phi_a', row 41 (line 42): not a number ('12V')",
    "non_uniform_t": "column 't', row 41 (line 42): not uniformly spaced",
    "non_increasing_t": "column 't', row 41 (line 42): not strictly increasing",
}


@pytest.fixture(scope="module")
def short_csv(records, tmp_path_factory):
    _, path = records[0.0]
    return pd.read_csv(path, dtype=str).iloc[:300]


@pytest.mark.parametrize("case", list(BAD))
def test_bad_data_one_line_nothing_written(case, short_csv, tmp_path, capsys):
    from jfdi._cli import main

    data = tmp_path / "bad.csv"
    _bad(short_csv, case).to_csv(data, index=False)
    out = tmp_path / "out"
    assert main(["detect", "dc_motor", str(data), "--out", str(out)]) == 2
    stdout, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jfdi: error:"), err
    assert BAD[case] in lines[0] and str(data) in lines[0]
    assert stdout == "" and not out.exists()


def test_bad_data_parquet_names_the_row(short_csv, tmp_path, model):
    frame = short_csv.astype(float)
    frame.loc[7, "phi_e"] = np.nan
    frame.to_parquet(tmp_path / "bad.parquet")
    with pytest.raises(jfdi.JfdiInputError, match=r"column 'phi_e', row 8: missing value"):
        jfdi.detect(model, tmp_path / "bad.parquet")


def test_bad_thresholds(model, short_csv, tmp_path, capsys):
    from jfdi._cli import main

    data = tmp_path / "ok.csv"
    short_csv.to_csv(data, index=False)
    for flag, msg in (
        ("foo=1", "unknown family 'foo'"),
        ("state=1,2", "needs one number or 3"),
        ("energy=-1", "must be a positive number"),
    ):
        assert (
            main(
                ["detect", "dc_motor", str(data), "--out", str(tmp_path / "o"), "--threshold", flag]
            )
            == 2
        )
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err
    assert not (tmp_path / "o").exists()


def test_cli_process_exit_2_without_traceback(short_csv, tmp_path):
    data = tmp_path / "bad.csv"
    _bad(short_csv, "non_numeric").to_csv(data, index=False)
    p = run_cli("detect", "dc_motor", data, "--out", tmp_path / "out")
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


# -- thresholds from a study ---------------------------------------------------------------------

STUDY = """\
name = "detect_study"
model = "dc_motor"
t_end = 6.0
dt = 0.001
scenarios = 4
[detector]
threshold = 0.1
isolation_thresholds = [0.02, 0.03, 0.04]
window = 0.5
"""


def test_study_thresholds_and_settings(model, records, tmp_path):
    _, path = records[1e-3]
    (tmp_path / "s.toml").write_text(STUDY)
    det = jfdi.detect(model, path, study=tmp_path / "s.toml", identify=False)
    assert det.calibration["method"] == "study"
    assert det.families["energy"]["threshold"] == 0.1
    assert det.families["state"]["threshold"] == {"phi_a": 0.02, "p": 0.03, "phi_e": 0.04}
    assert det.settings["window"] == 0.5 and det.isolated == "b"
    # A given family overrides the study's.
    det = jfdi.detect(
        model, path, study=tmp_path / "s.toml", thresholds={"energy": 0.2}, identify=False
    )
    assert det.families["energy"]["threshold"] == 0.2
    assert det.families["state"]["threshold"]["p"] == 0.03
    (tmp_path / "dt.toml").write_text(STUDY.replace("dt = 0.001", "dt = 0.002"))
    with pytest.raises(jfdi.JfdiInputError, match="dt = 0.002 is not the data's sampling"):
        jfdi.detect(model, path, study=tmp_path / "dt.toml")
    rlc = STUDY.replace('"dc_motor"', '"rlc"').replace("0.02, 0.03, 0.04", "0.02, 0.03")
    (tmp_path / "m.toml").write_text(rlc)
    with pytest.raises(jfdi.JfdiInputError, match="its model 'rlc' is not the model"):
        jfdi.detect(model, path, study=tmp_path / "m.toml")
