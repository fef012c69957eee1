"""Identification in a study's chunks (jfdi._study.identify, jfdi._identify.joint): the
``[identify]`` parser, the window prediction against the simulation's plant, its derivative
in the onset, and one chunk of a small study identified end to end.

References: the plant that generated the data (RK4 with its step split at the onset), central
finite differences, the faults that generated the scenarios (noise-free: the fit must return
them), and hand-computed medians, quantiles and coverage.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import jfdi
from jfdi._errors import JfdiInputError
from jfdi._identify import joint as J
from jfdi._simulate.config import SimConfig
from jfdi._study import identify as I
from jfdi._study.generate import ScenarioTable, generate_scenarios
from jfdi._study.kernel import make_runner
from jfdi._study.spec import Study

DT = 1e-3


def test_identify_section():
    """A study file's ``[identify]``: the settings identification runs with, what the
    resolved study.toml writes back (only when not the default), and one-line errors naming
    the section and key."""
    base = jfdi.load_study("paper_dc_motor").to_dict()
    assert "identify" not in base
    assert I.study_identify(Study.from_dict(base)) == I.IdentifySettings(False, None, I.ITERATIONS)
    d = base | {"identify": {"enabled": True, "window": 0.5}}
    study = Study.from_dict(d, source="s.toml")
    assert I.study_identify(study) == I.IdentifySettings(True, 0.5, I.ITERATIONS)
    assert study.to_dict()["identify"] == {"enabled": True, "window": 0.5, "iterations": 4}
    for table, msg in (
        ({"enable": True}, r"unknown key 'enable' in \[identify\]"),
        ({"enabled": 1}, r"\[identify\] enabled: must be true or false"),
        ({"window": -1.0}, r"\[identify\] window: must be positive"),
        ({"window": float("nan")}, r"\[identify\] window: "),
        ({"iterations": 0}, r"\[identify\] iterations: must be positive"),
        ({"iterations": 2.5}, r"\[identify\] iterations: must be an integer"),
        ({"iterations": True}, r"\[identify\] iterations: must be an integer"),
    ):
        with pytest.raises(JfdiInputError, match=msg) as e:
            Study.from_dict(base | {"identify": table}, source="s.toml")
        assert str(e.value).startswith("s.toml: ") and "\n" not in str(e.value)


def _table(param, magnitude, onset, noise):
    n = len(param)
    kind = np.zeros(n, int)
    return ScenarioTable(
        np.asarray(param), kind, np.asarray(magnitude, float), np.asarray(onset, float),
        np.asarray(onset, float), np.asarray(noise, float), np.ones((7, n)),
    )  # fmt: skip


@pytest.fixture(scope="module")
def window():
    """The plant's states and noise-free channels of a b fault (onset between samples) and a
    La fault (onset on a sample), and a jitted window prediction."""
    model = jfdi.load_model("dc_motor")
    config = SimConfig.make(0.2, DT, noise=False)
    names = model.parameter_names
    onsets = np.array([110.3, 112.0]) * DT
    table = _table([names.index("b"), names.index("La")], [0.6, -0.3], onsets, [0.0, 0.0])
    arrays = I._arrays(table, np.arange(2), 0, 0)
    truth = I._truth(model, arrays)
    start, length = 100, 40
    buf = eqx.filter_jit(I._states)(model, config, truth, config.n_steps)
    meas = I._measured(model, config, truth, buf, jnp.full(2, start, jnp.int32), length)
    plan = J.Plan(model, DT, 1, length)

    @jax.jit
    def predict(index, value, onset, x0):  # the channels and their derivative in the onset
        no = jnp.asarray(False)
        lane = J.Lane(meas[0], jnp.ones(5), jnp.asarray(start), index, x0, x0, no, no)

        def f(tau):
            return J.predict(plan, lane, value[None], tau[None], x0)

        return jax.jvp(f, (onset,), (jnp.ones_like(onset),))

    values = np.asarray(truth.faults.value[0])
    return {
        "model": model,
        "index": np.asarray(arrays["param"]),
        "values": values,
        "onsets": onsets,
        "x0": np.asarray(buf[start]).T,  # (lane, state)
        "meas": np.asarray(meas),
        "predict": predict,
    }


def test_prediction_is_the_plant(window):
    """The window's RK4 steps split at the onset as the plant's do: the same channels (states
    and outputs) from the plant's state at the window's start, whether the onset lies
    between samples (b) or on one (La: an output the parameter enters jumps there)."""
    w = window
    for lane in range(2):
        pred, _ = w["predict"](
            w["index"][lane], jnp.asarray(w["values"][lane]), jnp.asarray(w["onsets"][lane]),
            jnp.asarray(w["x0"][lane]),
        )  # fmt: skip
        np.testing.assert_allclose(pred, w["meas"][lane], rtol=1e-12, atol=1e-12)


def test_onset_derivative(window):
    """The prediction's forward-mode derivative in the onset: central differences between
    samples; on a sample, the derivative from the left (the state there still feels the
    onset; just after it, that sample is before the onset: a kink, no jump)."""
    w = window
    b, x0, v = w["index"][0], jnp.asarray(w["x0"][0]), jnp.asarray(w["values"][0])

    def f(tau):
        return w["predict"](b, v, tau, x0)[0]

    for tau, side in ((np.float64(110.3 * DT), "central"), (np.float64(110.0 * DT), "left")):
        tau = jnp.asarray(tau)
        d = w["predict"](b, v, tau, x0)[1]
        h = 1e-3 * DT  # inside the sample interval; far above the rounding of f
        if side == "central":
            fd, tol = (f(tau + h) - f(tau - h)) / (2 * h), 1e-5
        else:
            fd, tol = (f(tau) - f(tau - h)) / h, 1e-2  # first order: O(h) off
        scale = np.max(np.abs(fd))
        assert scale > 0
        np.testing.assert_allclose(d, fd, atol=tol * scale)
    # Continuous across the sample.
    eps = 1e-9
    jump = f(jnp.asarray(110 * DT + eps)) - f(jnp.asarray(110 * DT - eps))
    assert np.max(np.abs(jump)) < 1e-6 * np.max(np.abs(w["meas"][0]))


def test_direct_parameters(chunk):
    """The channels of the DC motor read the inductances (the currents are outputs), not the
    resistances nor the inertia (the measured momentum is a state)."""
    model = chunk["model"]
    flags = I._prepared(chunk["runner"])[2]  # the study's, computed once
    direct = dict(zip(model.parameter_names, flags["direct"], strict=True))
    assert direct["La"] and direct["Le"]
    assert not direct["Ra"] and not direct["b"] and not direct["J"]


@pytest.fixture(scope="module")
def chunk():
    """One chunk of a small study identified: abrupt and drift faults of b, Re, La, with and
    without noise, onsets anywhere."""
    study = Study(
        name="identify",
        model="dc_motor",
        t_end=1.0,
        dt=DT,
        scenarios=48,
        seed=5,
        healthy_fraction=0.15,
        parameters=("b", "Re", "La"),
        kinds=("abrupt", "drift"),
        magnitude=(-0.4, 0.3),
        onset=(0.3, 0.7),
        noise=(0.0, 1e-3),
    )
    model = jfdi.load_model("dc_motor")
    n = study.scenarios
    # The threshold from healthy runs of the same compiled kernel (no calibration compile).
    runner = make_runner(study, model, np.inf, n)
    healthy = generate_scenarios(study.replace(healthy_fraction=1.0), model, n, seed=99)
    score = runner.run(healthy, 0, n, index_offset=1 << 20).score
    runner = dataclasses.replace(runner, detector=eqx.tree_at(
        lambda d: d.threshold, runner.detector, jnp.asarray(1.5 * np.max(score))
    ))  # fmt: skip
    table = generate_scenarios(study, model)
    summary = runner.run(table, 0, n)
    settings = I.IdentifySettings(True)
    cols = I.identify_chunk(runner, table, 0, n, summary, settings)
    return {
        "model": model,
        "runner": runner,
        "table": table,
        "summary": summary,
        "cols": cols,
        "settings": settings,
    }


def test_chunk_columns(chunk):
    """Every row has the five columns; exactly the detected abrupt parametric rows with the
    alarm after the onset are identified; the noise-free ones to rounding (value and onset),
    the noisy ones inside a few sd (the interval is calibrated on larger studies:
    benchmarks/README.md)."""
    t, s, cols, model = chunk["table"], chunk["summary"], chunk["cols"], chunk["model"]
    n = len(t)
    assert set(cols) == set(I.COLUMNS) and all(v.shape == (n,) for v in cols.values())
    want = I.identifiable(t, 0, n, s.status, s.alarm)
    assert want.sum() >= 15 and np.any(t.kind == 1) and np.any(t.healthy)
    got = np.isfinite(cols["estimate_value"])
    np.testing.assert_array_equal(got, want)
    assert not np.any(cols["estimate_ok"][~want])
    nominal = np.asarray([float(model.params[k]) for k in model.parameter_names])[t.param]
    true = nominal * (1 + t.magnitude)
    clean = want & (t.noise == 0)
    noisy = want & (t.noise > 0)
    assert clean.sum() >= 5 and noisy.sum() >= 5
    np.testing.assert_allclose(cols["estimate_value"][clean], true[clean], rtol=1e-6)
    # The onset where it lies in the search range (the window before the alarm); one before
    # it leaves the whole window faulty: the value still fits, the onset sits at its start.
    span = I.Geometry.of(chunk["settings"], chunk["runner"].config).span * DT
    inside = clean & (s.alarm - t.onset < span)
    assert inside.sum() >= 5
    np.testing.assert_allclose(cols["estimate_onset"][inside], t.onset[inside], atol=1e-3 * DT)
    assert np.all(np.abs(cols["estimate_rel_error"][clean]) < 1e-5)
    assert np.all(cols["estimate_ok"][clean])
    z = (cols["estimate_value"][noisy] - true[noisy]) / cols["estimate_sd"][noisy]
    assert np.all(np.abs(z) < 6) and np.median(np.abs(z)) < 2
    inside = noisy & (s.alarm - t.onset < span)
    assert np.all(np.abs(cols["estimate_onset"][inside] - t.onset[inside]) < 5 * DT)


def test_chunk_slice_with_offset(chunk):
    """A table holding only a slice of the chunk, with its index offset (the Dask executor's
    form): the same estimates for those scenarios."""
    t, s, cols = chunk["table"], chunk["summary"], chunk["cols"]
    lo, hi = 9, 33
    part = ScenarioTable(*(getattr(t, f.name)[..., lo:hi] for f in dataclasses.fields(t)))
    sub = jax.tree.map(lambda a: a[..., lo:hi], s)
    got = I.identify_chunk(chunk["runner"], part, 0, hi - lo, sub, chunk["settings"], lo)
    for k in I.COLUMNS:
        np.testing.assert_allclose(got[k], cols[k][lo:hi], rtol=1e-9, equal_nan=True)
    off = I.identify_chunk(chunk["runner"], t, 0, 4, s, I.IdentifySettings(False))
    assert np.all(np.isnan(off["estimate_value"])) and not np.any(off["estimate_ok"])


def test_identification_summary():
    frame = pd.DataFrame(
        {
            "fault": ["b", "b", "Re", "Re", "none"],
            "estimate_value": [1.0, 1.0, 2.0, 2.0, np.nan],
            "estimate_rel_error": [0.1, -0.3, 0.2, np.nan, np.nan],
            "estimate_ok": [True, False, True, True, False],
        }
    )
    s = I.identification_summary(frame)
    assert s["identified"] == 4 and "none" not in s["by_fault"] and "failed" not in s
    assert s["median_abs_rel_error"] == pytest.approx(0.2)
    assert s["p90_abs_rel_error"] == pytest.approx(np.quantile([0.1, 0.2, 0.3], 0.9))
    assert s["coverage"] == pytest.approx(0.75)
    assert s["by_fault"]["b"]["coverage"] == 0.5 and s["by_fault"]["Re"]["identified"] == 2
    assert s["by_fault"]["Re"]["median_abs_rel_error"] == pytest.approx(0.2)
    # With the chunk's columns: a detected abrupt parametric row without an estimate failed.
    frame["detected"] = [True, True, True, True, True]
    frame["kind"] = ["abrupt", "abrupt", "abrupt", "drift", "abrupt"]
    frame["target"] = ["parameter"] * 4 + ["none"]
    frame["early_alarm"] = False
    frame.loc[1, "estimate_value"] = np.nan
    s = I.identification_summary(frame)
    assert s["failed"] == 1 and s["identified"] == 3 and s["coverage"] == 1.0


def test_covariance_holds_an_uninformed_combination_fixed():
    # A regular JᵀJ: its inverse, bit for bit. A column that is a combination of the others
    # (an onset at the window's first sample, whose shift is a change of initial state):
    # every variance finite, the value's the one with that column dropped (held fixed).
    from jfdi._identify.joint import _covariance

    rng = np.random.default_rng(4)
    jac = rng.normal(size=(200, 4)) * np.array([1.0, 30.0, 1e3, 1e-2])
    ata = jac.T @ jac
    np.testing.assert_array_equal(np.asarray(_covariance(ata[None]))[0], np.linalg.inv(ata))
    pinned = np.column_stack([jac[:, :1], jac[:, 2:] @ np.array([2e-3, 5.0]), jac[:, 2:]])
    ata = pinned.T @ pinned
    cov = np.asarray(_covariance(ata[None]))[0]
    assert np.all(np.isfinite(cov))
    fixed = np.delete(np.delete(ata, 1, 0), 1, 1)
    np.testing.assert_allclose(cov[0, 0], np.linalg.inv(fixed)[0, 0], rtol=1e-6)
    # Ill-conditioned but regular (cond(J) ≈ 10⁵): still its inverse, bit for bit.
    weak = np.column_stack([jac, jac[:, 1] * (1 + 1e-5 * rng.normal(size=200))])
    ata = weak.T @ weak
    np.testing.assert_array_equal(np.asarray(_covariance(ata[None]))[0], np.linalg.inv(ata))
    # A value the window does not inform at all (its column zero): NaN, not identified.
    blind = np.column_stack([np.zeros(200), jac[:, 1:]])
    assert np.isnan(np.asarray(_covariance((blind.T @ blind)[None]))[0][0, 0])
