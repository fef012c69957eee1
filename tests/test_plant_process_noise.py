"""Process noise in the RK4 plant (Euler–Maruyama increments √h·σ·c_i·ξ after each RK4 step):
its variance growth, independence, exempt states, the split into batches, its footprint on
the measured-form isolation residual, and the refusals.

References: a free integrator (ẋ = 0) driven by the noise is σ·W(t), so its variance is σ²t
at every t, its increments are independent with variance σ²·dt, and its measured-form state
residual is exactly x(t) − x(t_w); on a damped oscillator the residual over a window of
length W is the integrated process noise to O((J·dt)²), variance σ²·W. Monte Carlo
tolerances are chi-square / normal quantiles at 10⁻⁶.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from helpers import no_alarm_detector

import jfdi

N, SIGMA, DT = 2000, 0.3, 0.01
_sim = eqx.filter_jit(jfdi.simulate)


def free_model():
    bg = jfdi.BondGraph("free").add("E", "Se", value=0.0).add("z", "0")
    bg.add("I1", "I", value=1.0, state="p1")
    bg.add("I2", "I", value=2.0, state="p2", initial=0.7, process_noise=0.0)
    bg.bond("E", "z").bond("z", "I1").bond("z", "I2")
    return bg.to_model()


def oscillator():
    """A damped mass–spring (m = 1, c = 0.5, b = 0.4) on a zero force: ṗ = −q/c − b·p/m,
    q̇ = p/m."""
    bg = jfdi.BondGraph("osc").add("E", "Se", value=0.0).add("s", "1")
    bg.add("m", "I", value=1.0, state="p", initial=0.3).add("c", "C", value=0.5, state="q")
    bg.add("b", "R", value=0.4)
    for e in ("m", "c", "b"):
        bg.bond("s", e)
    return bg.bond("E", "s").to_model()


def batch_scenario(model, n, process, noise=0.0, faults=None, seed=0):
    """``n`` lanes (healthy unless ``faults``), noise σ on every channel, process noise."""
    nch = model.n_states + model.n_inputs
    return jfdi.Scenario(
        {k: jnp.full((n,), v) for k, v in model.params.items()},
        jfdi.Faults.none() if faults is None else faults,
        jnp.full((nch, n), noise),
        jfdi.scenario_keys(seed, np.arange(n)),
        jnp.asarray(np.full(n, float(process))),
    )


def chi2_ok(x, var):
    """Σx²/var ~ χ²(n) for n zero-mean normals of variance ``var`` (10⁻⁶ two-sided)."""
    n = x.size
    s = float(np.sum(x**2) / var)
    return scipy.stats.chi2.ppf(1e-6, n) < s < scipy.stats.chi2.ppf(1 - 1e-6, n)


@pytest.fixture(scope="module")
def free_run():
    model = free_model()
    config = jfdi.SimConfig.make(1.0, DT, substeps=3, noise=True, process=True)
    scenario = batch_scenario(model, N, SIGMA, noise=0.01)
    det = jfdi.Detector(jnp.asarray(np.inf), jnp.zeros(0), window=25)
    _, traj = _sim(model, scenario, config, det, record=("x", "x_meas", "r"))
    return model, traj


def test_free_integrator_variance_grows_as_sigma_squared_t(free_run):
    _, traj = free_run
    p = traj["x"][:, 0]  # (time, lanes)
    for k in (5, 20, 50, 100):
        t = k * DT
        assert chi2_ok(p[k], SIGMA**2 * t), (t, np.var(p[k]), SIGMA**2 * t)
        assert abs(p[k].mean()) < 5 * SIGMA * np.sqrt(t / N)  # the mean is unaffected
    # Increments: variance σ²·dt, independent across samples (every substep its own normals).
    d = np.diff(p, axis=0)
    assert chi2_ok(d, SIGMA**2 * DT)
    rho = np.corrcoef(d[:-1].ravel(), d[1:].ravel())[0, 1]
    assert abs(rho) < 5 / np.sqrt(d[1:].size)
    # Independent of the measurement noise (another counter stream).
    meas = traj["x_meas"][1:, 0] - traj["x"][1:, 0]
    for lag in (0, 1):
        rho = np.corrcoef(meas[lag:].ravel(), d[: d.shape[0] - lag].ravel())[0, 1]
        assert abs(rho) < 5 / np.sqrt(meas.size)


def test_exempt_state_gets_none(free_run):
    _, traj = free_run
    np.testing.assert_array_equal(traj["x"][:, 1], 0.7)


def test_free_residual_is_the_integrated_noise(free_run):
    # ẋ = 0: the measured-form residual is x(t) − x(t_w) (window 25 samples), the process
    # noise since the last restart, whose variance is σ²·(t − t_w).
    _, traj = free_run
    x, r = traj["x_meas"][:, 0], traj["r"][:, 0]
    k = np.arange(x.shape[0])
    restart = (k // 25) * 25
    np.testing.assert_allclose(r, x - x[restart], rtol=0, atol=1e-12)


def test_residual_spread_matches_sigma_squared_window():
    # The measured-form residual over a window is the process noise integrated over it (the
    # trapezoid of f on the noisy path is off by O((J·dt)²) in variance): variance σ²·W.
    model = oscillator()
    sigma, w = 0.05, 20
    config = jfdi.SimConfig.make(2.0, DT, noise=False, process=True)  # 10 substeps
    det = jfdi.Detector(jnp.asarray(np.inf), jnp.zeros(0), window=w)
    _, traj = _sim(model, batch_scenario(model, N, sigma), config, det, record=("r",))
    r = traj["r"]  # (time, state, lanes)
    ends = np.arange(w - 1, r.shape[0], w)  # each window's last sample, (w − 1)·dt after
    for i in range(model.n_states):
        assert chi2_ok(r[ends, i], sigma**2 * (w - 1) * DT), (i, np.var(r[ends, i]))
    assert not chi2_ok(r[ends, 0], 1.1 * sigma**2 * (w - 1) * DT)  # 10 % off: refused


def test_results_do_not_depend_on_the_batch_split():
    # Faulty lanes (abrupt and drift, instants inside sample intervals: split steps, whose
    # segments draw their own normals) with measurement and process noise, 24 scenarios in
    # two batches of 16, lanes 0–15 and 8–23: lanes 8–15 (second half of one, first half of
    # the other) get the same bits with other batch-mates at other positions.
    model = oscillator()
    rng = np.random.default_rng(5)
    n = 24
    onset = rng.uniform(0.1, 0.9, n)
    faults = jfdi.Faults(
        jnp.asarray(rng.integers(0, 3, n))[None],
        jnp.asarray(rng.integers(0, 2, n))[None],
        jnp.asarray(rng.uniform(0.2, 0.8, n))[None],
        jnp.asarray(onset)[None],
        jnp.asarray(onset + 0.123)[None],
        jnp.asarray(np.arange(n) % 4 != 0)[None],
    )
    scen = batch_scenario(model, n, 0.05, noise=1e-3, faults=faults)
    config = jfdi.SimConfig.make(1.0, DT, max_step=DT / 2, process=True)
    det = no_alarm_detector([1e-3, 1e-1])
    runs = []
    for lo in (0, 8):
        part = jax.tree.map(lambda a: a[..., lo : lo + 16], scen)  # noqa: B023
        runs.append(_sim(model, part, config, det, record=("x",)))
    (first, tf), (second, ts) = runs
    for name in ("status", "score", "alarm", "crossings", "r_max", "x_max", "rd_final"):
        a, b = np.asarray(getattr(first, name))[..., 8:], np.asarray(getattr(second, name))[..., :8]
        assert np.array_equal(a, b, equal_nan=True), name
    np.testing.assert_array_equal(tf["x"][..., 8:], ts["x"][..., :8])
    # The noise is there: with σ = 0 the plant differs.
    zero = eqx.tree_at(lambda s: s.process, scen, jnp.zeros(n))
    _, tz = _sim(model, jax.tree.map(lambda a: a[..., :16], zero), config, det, record=("x",))
    assert np.abs(tz["x"] - tf["x"]).max() > 1e-3


def test_refusals():
    with pytest.raises(jfdi.JfdiInputError, match="SimConfig.process: the diffrax plant has no"):
        jfdi.SimConfig.make(1.0, DT, plant="diffrax", process=True)
    with pytest.raises(jfdi.JfdiInputError, match="SimConfig.process must be true or false"):
        jfdi.SimConfig.make(1.0, DT, process=1)
    model = free_model()
    with pytest.raises(jfdi.JfdiInputError, match=r"process noise σ must be >= 0 \(got -0.1\)"):
        jfdi.make_scenario(model, process=-0.1)
    with pytest.raises(jfdi.ModelError, match="element 'I1': process_noise: must be >= 0"):
        jfdi.BondGraph("m").add("I1", "I", value=1.0, process_noise=-1.0)
    with pytest.raises(jfdi.ModelError, match="unknown key 'process_noise' for type R"):
        jfdi.BondGraph("m").add("R1", "R", value=1.0, process_noise=0.0)
    assert model.process_noise_factors() == (1.0, 0.0)
