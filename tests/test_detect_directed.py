"""The ``directed`` statistic (jfdi._detect.families, jfdi._residuals.sensitivity): the
log-likelihood-ratio CUSUM of a designed parameter fault in the ARRs' increments.

References: a numpy CUSUM of u·y − u²/2 (y = Δr/σ, u = −δ·Δs/σ) written from the formula; the
ARRs' sensitivity ∂r/∂friction = −∫ŵ dt on the friction rig, with ŵ a numpy steady-state
Kalman fusion of the recorded speed and acceleration; the friction rig's ARR CUSUM on the same
scenarios (the statistic designed for the fault is faster).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import friction_rig_detect

import jfdi
from jfdi._detect.families import FamilySettings, family_detector, run_family


def _restart_prev(x, restart, lag):
    """x at the previous sample, 0 at the first sample of each restart window."""
    prev = np.vstack([np.zeros((1, x.shape[1])), x[:-1]])
    k = np.arange(x.shape[0])
    prev[((k - lag) % restart == 0) & (k >= lag)] = 0.0
    return prev


def test_directed_stream_matches_numpy():
    rng = np.random.default_rng(5)
    n, m, restart, dt = 400, 3, 50, 0.01
    r = np.cumsum(rng.normal(size=(n, m)), axis=0) * 0.1
    s = np.cumsum(rng.normal(size=(n, m)), axis=0) * 0.05
    spread = np.array([0.1, 0.2, 0.05])
    settings = FamilySettings("directed", parameter="b", magnitude=-0.5)
    det = family_detector("arr", settings, 4.0, spread, dt, nominal={"b": 2.0})
    score, alarm, peaks = (np.asarray(v) for v in run_family(det, r, dt, restart, s))
    y = (r - _restart_prev(r, restart, 1)) / spread
    u = -(2.0 * -0.5) * (s - _restart_prev(s, restart, 1)) / spread
    ll = u * y - 0.5 * u * u
    cs, best, ref = np.zeros(m), np.zeros(m), np.empty(n)
    for k in range(n):
        cs = np.maximum(0.0, cs + ll[k])
        best = np.maximum(best, cs)
        ref[k] = best.max()
    np.testing.assert_allclose(score, ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(peaks, best, rtol=1e-12, atol=1e-12)
    first = int(np.argmax(ref > 4.0))
    assert ref.max() > 4.0 and float(alarm) == pytest.approx(first * dt)


def _fused(w, a, dt, sw, sa):
    q, rr = (sa * dt) ** 2, sw**2
    p = 0.5 * (q + np.sqrt(q * q + 4 * q * rr))
    gain = p / (p + rr)
    out = np.empty_like(w)
    out[0] = w[0]
    for k in range(1, len(w)):
        pred = out[k - 1] + dt * 0.5 * (a[k - 1] + a[k])
        out[k] = pred + gain * (w[k] - pred)
    return out


def test_friction_rig_sensitivity_and_alarm(tmp_path):
    """On a noisy rig log, ∂arr/∂friction of both ARRs is −∫ŵ dt over their restart window,
    ŵ fused from w and a as the numpy filter does; the directed rule alarms after the onset
    and isolates {J, friction}."""
    det, path = friction_rig_detect(tmp_path, "friction_rig_directed", seed=4)
    stat = det.families["arr"]["statistic"]
    assert stat["name"] == "directed"
    assert det.alarm == stat["alarm"] and 10.0 <= det.alarm <= 11.0
    assert det.isolated == "J|friction"
    res = pd.read_parquet(tmp_path / "out" / "residuals.parquet")
    data = pd.read_csv(path)
    sigma = json.loads((tmp_path / "out" / "detection.json").read_text())["noise"]["sigma"]
    dt = 0.01
    what = _fused(data["w"].to_numpy(), data["a"].to_numpy(), dt, sigma["w"], sigma["a"])
    integral = np.concatenate([[0.0], np.cumsum(0.5 * dt * (what[1:] + what[:-1]))])
    restart = int(round(det.settings["window"] / dt))
    k = np.arange(len(integral))
    start = np.where(k % restart == 0, k - restart, (k // restart) * restart)
    ref = -(integral - integral[np.maximum(start, 0)])
    for a in ("a", "w"):
        got = res[f"sensitivity_arr_{a}"].to_numpy()
        # The loop's quadrature adds its end correction (O(dt²) of the window's integral).
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-4 * np.abs(ref).max())


@pytest.fixture(scope="module")
def rig_runs(tmp_path_factory):
    """The friction rig's directed and CUSUM studies on the same 200 scenarios."""
    out = {}
    for name in ("friction_rig_directed", "friction_rig"):
        study = jfdi.load_study(name).replace(scenarios=200, calibration=64)
        folder = tmp_path_factory.mktemp(name)
        jfdi.run_study(study, folder)
        out[name] = (
            json.loads((folder / "summary.json").read_text()),
            pd.read_parquet(folder / "scenarios.parquet"),
        )
    return out


def test_directed_is_faster_on_its_fault(rig_runs):
    directed, _ = rig_runs["friction_rig_directed"]
    cusum, _ = rig_runs["friction_rig"]
    d, c = directed["families"]["arr"], cusum["families"]["arr"]
    assert d["detection_rate"] >= 0.97 and c["detection_rate"] >= 0.97
    assert d["delay"]["median"] < c["delay"]["median"]
    assert (d["statistic"], d["parameter"], d["magnitude"]) == ("directed", "friction", 9.0)
    assert d["score"].startswith("CUSUM of the log-likelihood ratio of friction × (1 + 9)")
