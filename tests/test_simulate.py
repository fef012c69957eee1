"""One fault scenario end to end: faulty plant, measurements, R_d, isolation (issue 3).

Covers: the plant against an independent scipy reference (abrupt fault off the sample grid,
drift fault), R_d against its closed form for dissipative faults, the fault-free energy floor,
each DC motor fault isolating to its Table I class, the parallel isolation form, reproducible
noise of the requested σ, 1000 scenarios through vmap equal to their single runs (and to the
states-major batched call, compiled once), bad input through the real ``jfdi simulate``
process, and solver failures as a per-scenario status.

Every horizon is short (≤ 10 s) and each configuration compiles once for the module: the file
runs in about a minute on a 2-core CPU.
"""

from __future__ import annotations

import concurrent.futures
import csv
import types

import equinox as eqx
import hypothesis
import hypothesis.strategies
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from helpers import run_cli
from scipy.integrate import cumulative_simpson, cumulative_trapezoid, solve_ivp

import jfdi

F = jfdi.FaultSpec
simulate_jit = eqx.filter_jit(jfdi.simulate)

# The model file's values (jfdi/models/dc_motor.toml).
NOMINAL = dict(Va=12.0, Ra=1.0, La=0.5, Ve=10.0, Re=10.0, Le=5.0, k=0.1, J=0.5, b=0.5)
TABLE_I_FAULTS = ["Ra", "Re", "b", "La", "J", "Le"]
EXPECTED_CLASS = {
    "Ra": {"Ra"},
    "Re": {"Re", "Le"},
    "b": {"b"},
    "La": {"J", "La", "k"},
    "J": {"J", "La", "k"},
    "Le": {"Re", "Le"},
}

# Shared horizon of the run_single tests (one compile for all of them).
T_END, DT = 5.0, 1e-3


@pytest.fixture(scope="module")
def model():
    return jfdi.load_model("dc_motor")


def no_alarm_detector(grid=()):
    return jfdi.Detector(jnp.asarray(np.inf), jnp.asarray(grid, float).reshape(-1))


# -- an independent reference: scipy on Eq. 9 ---------------------------------------------------


def dc_motor_rhs(x, p):
    """Eq. 9 of the paper in the PH states (φ_a, p, φ_e), modulus k·φ_e."""
    phi_a, mom, phi_e = x
    i_a, omega, i_e = phi_a / p["La"], mom / p["J"], phi_e / p["Le"]
    return np.array(
        [
            p["Va"] - p["Ra"] * i_a - p["k"] * phi_e * omega,
            p["k"] * phi_e * i_a - p["b"] * omega,
            p["Ve"] - p["Re"] * i_e,
        ]
    )


def reference_states(ts, faults):
    """States at the samples ``ts`` (from x(0) = 0) by DOP853, integrated piecewise between the
    fault instants; inside each piece an abrupt fault takes the value of the piece's side."""
    breaks = sorted({f.t0 for f in faults} | {f.t1 for f in faults if f.t1 is not None})
    edges = [0.0, *[b for b in breaks if 0 < b < ts[-1]], float(ts[-1])]
    out = np.zeros((len(ts), 3))
    x = np.zeros(3)
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        mid = (a + b) / 2

        def params(t, mid=mid):
            p = dict(NOMINAL)
            for f in faults:
                if f.t1 is None:
                    if mid >= f.t0:
                        p[f.param] = f.value
                else:
                    s = np.clip((t - f.t0) / (f.t1 - f.t0), 0.0, 1.0)
                    p[f.param] = NOMINAL[f.param] + s * (f.value - NOMINAL[f.param])
            return p

        sel = np.nonzero((ts > a) & (ts <= b))[0]
        t_eval = np.append(ts[sel], b) if sel.size == 0 or ts[sel[-1]] != b else ts[sel]
        sol = solve_ivp(
            lambda t, x: dc_motor_rhs(x, params(t)),
            (a, b),
            x,
            method="DOP853",
            rtol=1e-10,
            atol=1e-12,
            t_eval=t_eval,
        )
        assert sol.success, sol.message
        out[sel] = sol.y[:, : sel.size].T
        x = sol.y[:, -1]
    return out


def relative_state_error(x, ref):
    """max over samples of |x − ref|, per state, normalised by that state's max |ref|."""
    return np.max(np.abs(x - ref), axis=0) / np.max(np.abs(ref), axis=0)


ABRUPT_B = F("b", 1.0, 1.2345)  # onset between the samples 1.234 and 1.235
DRIFT_LA = F("La", 0.7, 0.5, 1.5)


@pytest.mark.parametrize(
    "faults",
    [[ABRUPT_B], [DRIFT_LA]],
    ids=["abrupt", "drift"],
)
def test_plant_matches_scipy(model, faults):
    """run_single's plant (fused RK4, 1 ms) against DOP853; both faults at once below."""
    run = jfdi.run_single(model, faults, t_end=T_END, dt=DT)
    x = run.trajectory["x"]
    assert x.shape == (int(round(T_END / DT)) + 1, 3)
    assert run.status == "ok"
    ref = reference_states(run.trajectory["t"], faults)
    err = relative_state_error(x, ref)
    assert np.all(err < 1e-6), err
    # Noise-free: the measured states are the plant's.
    np.testing.assert_array_equal(run.trajectory["x_meas"], x)


COARSE = dict(t_end=T_END, dt=1e-2, max_step=1e-2, threshold=1.0, iso_thresholds=1.0)


def test_plant_matches_scipy_coarse_samples(model):
    """Both faults at once, dt = 10 ms, one RK4 step per sample; the intervals holding an
    onset are split there."""
    faults = [ABRUPT_B, DRIFT_LA]
    run = jfdi.run_single(model, faults, **COARSE)
    ref = reference_states(run.trajectory["t"], faults)
    err = relative_state_error(run.trajectory["x"], ref)
    assert np.all(err < 1e-6), err


def test_diffrax_plant_matches_scipy(model):
    """The adaptive diffrax plant (steps onto the fault instants), one scenario."""
    faults = [ABRUPT_B, DRIFT_LA]
    config = jfdi.SimConfig.make(T_END, DT, plant="diffrax", noise=False)
    scenario = jfdi.make_scenario(model, faults)
    summary, traj = simulate_jit(model, scenario, config, no_alarm_detector(), True)
    assert int(summary.status) == 0
    ts = np.asarray(traj["t"])
    np.testing.assert_allclose(ts, np.arange(len(ts)) * DT, rtol=0, atol=1e-12)
    err = relative_state_error(np.asarray(traj["x"]), reference_states(ts, faults))
    assert np.all(err < 1e-6), err


def test_run_single_diffrax_plant_matches_scipy(model):
    faults = [ABRUPT_B, DRIFT_LA]
    run = jfdi.run_single(model, faults, t_end=2.0, dt=DT, plant="diffrax")
    ref = reference_states(run.trajectory["t"], faults)
    err = relative_state_error(run.trajectory["x"], ref)
    assert np.all(err < 1e-6), err


# -- R_d: closed form and floor -----------------------------------------------------------------


def supplied_energy(traj):
    """∫₀ᵗ |yᵀu| dτ at every sample (trapezoid on the samples)."""
    power = np.sum(traj["y_meas"] * traj["u"], axis=1)
    return cumulative_trapezoid(np.abs(power), traj["t"], initial=0.0)


@pytest.mark.parametrize(
    "param,value,state,storage",
    [("b", 0.8, 1, "J"), ("Ra", 1.5, 0, "La")],
    ids=["b", "Ra"],
)
def test_rd_closed_form_dissipative_fault(model, param, value, state, storage):
    """R_d(t) = ∫_{t0}^t Δθ·(x_i/θ_storage)² dτ after an abrupt fault on a resistor: the plant
    dissipates more than the nominal model says, everything else balances."""
    t0 = 1.0  # on the sample grid: the power term jumps there
    run = jfdi.run_single(model, [F(param, value, t0)], t_end=T_END, dt=DT)
    tr = run.trajectory
    t, rd = tr["t"], tr["R_d"]
    i0 = int(np.argmin(np.abs(t - t0)))
    assert abs(t[i0] - t0) < 1e-12
    delta = value - NOMINAL[param]
    power = delta * (tr["x"][:, state] / NOMINAL[storage]) ** 2
    # The reference integral by Simpson's rule (O(dt⁴), far below the tolerance).
    expected = cumulative_simpson(power[i0:], x=t[i0:], initial=0.0)

    final = abs(rd[-1])
    assert final > 10.0  # tens of joules: a clear fault
    # After the onset, R_d grows by the closed form (to the quadrature error).
    assert np.max(np.abs((rd[i0:] - rd[i0]) - expected)) < 1e-6 * final
    assert np.all(np.diff(rd[i0:]) > 0)
    # Before it, R_d stays at the quadrature floor.
    e_in = supplied_energy(tr)
    assert np.max(np.abs(rd[: i0 + 1])) < 1e-6 * e_in[i0]
    # Hence the absolute closed form holds to 1e-6 of the final value.
    assert np.max(np.abs(rd[i0:] - expected)) < 2e-6 * final
    assert run.detected and t0 <= run.alarm <= t0 + 2 * DT


def test_rd_floor_fault_free(model):
    """Fault-free, noise-free, float64: max |R_d| < 1e-6 × ∫|yᵀu| over 10 s at dt = 1 ms."""
    config = jfdi.SimConfig.make(10.0, 1e-3, noise=False)
    scenario = jfdi.make_scenario(model)
    summary, _ = simulate_jit(model, scenario, config, no_alarm_detector())
    assert int(summary.status) == 0
    energy = float(summary.energy_in)
    assert 900 < energy < 1100  # ~106 W at steady state
    assert float(summary.score) < 1e-6 * energy
    assert abs(float(summary.rd_final)) <= float(summary.score)
    assert np.isnan(float(summary.alarm))


# -- isolation ----------------------------------------------------------------------------------


@pytest.mark.parametrize("param", TABLE_I_FAULTS)
def test_single_fault_isolates_to_its_class(model, param):
    value = 1.3 * NOMINAL[param]
    run = jfdi.run_single(model, [F(param, value, 2.0)], t_end=T_END, dt=DT)
    assert run.status == "ok"
    assert run.detected
    assert 2.0 <= run.alarm <= 2.0 + 2 * DT
    assert run.table.class_of_parameter(param) == EXPECTED_CLASS[param]
    assert run.isolated == run.table.class_of_parameter(param)
    assert run.isolated_label() == "|".join(sorted(EXPECTED_CLASS[param]))
    # Nothing before the onset.
    before = run.trajectory["t"] < 2.0
    assert np.max(np.abs(run.trajectory["R_d"][before])) < run.threshold


def test_gyrator_fault_is_power_conserving(model):
    """A fault on k changes the dynamics of φ_a and p but dissipates nothing: R_d stays at its
    fault-free floor (no energetic alarm) while the residual pattern is {φ_a, p}."""
    run = jfdi.run_single(model, [F("k", 0.13, 2.0)], t_end=T_END, dt=DT)
    damper = jfdi.run_single(model, [F("b", 0.65, 2.0)], t_end=T_END, dt=DT)  # also +30%
    rd = np.max(np.abs(run.trajectory["R_d"]))
    assert rd < run.threshold
    assert rd < 1e-6 * supplied_energy(run.trajectory)[-1]
    assert rd < 1e-5 * np.max(np.abs(damper.trajectory["R_d"]))
    assert not run.detected and run.isolated is None and run.isolated_label() == ""
    assert run.pattern == {"phi_a", "p"}
    assert run.table.class_of(run.pattern) == {"J", "La", "k"}


def test_parallel_form_spreads_the_fault(model):
    """Free-running nominal model: the b fault also shows on φ_a (through the gyrator)."""
    faults = [F("b", 1.0, 2.0)]
    measured = jfdi.run_single(model, faults, t_end=T_END, dt=DT)
    parallel = jfdi.run_single(model, faults, t_end=T_END, dt=DT, form="parallel")
    r_meas = np.max(np.abs(measured.trajectory["r"]), axis=0)
    r_par = np.max(np.abs(parallel.trajectory["r"]), axis=0)
    i_a, i_p, i_e = (model.state_names.index(s) for s in ("phi_a", "p", "phi_e"))
    assert measured.pattern == {"p"}
    assert r_par[i_a] > 1e3 * r_meas[i_a]
    assert r_par[i_a] > 1e-2  # a macroscopic deviation, not numerical noise
    assert "phi_a" in parallel.pattern
    assert r_par[i_e] < parallel.iso_thresholds[i_e]  # φ_e is decoupled
    # Same plant, same R_d: only the isolation residuals differ.
    np.testing.assert_array_equal(parallel.trajectory["x"], measured.trajectory["x"])
    np.testing.assert_allclose(parallel.trajectory["R_d"], measured.trajectory["R_d"])
    assert r_meas[i_p] > 1e-2


# -- one compiled configuration for the noise, batch and failure tests -------------------------

N_SCENARIOS = 1000


@pytest.fixture(scope="module")
def short(model):
    """1 s at dt = 10 ms with noise: ``single`` (jitted ``simulate`` with trajectories; one
    scenario, or a states-major batch), ``vmapped`` (jitted vmap over a trailing batch axis,
    at most one trace) and ``counted`` (its traced function)."""
    config = jfdi.SimConfig.make(1.0, 1e-2, noise=True)
    # Healthy max |R_d| is ~0.02 J here (σ = 1e-3, dt = 10 ms).
    det = jfdi.Detector(jnp.asarray(0.1), jnp.asarray([1e-3, 1e-1, 1.0]))

    def run_vmapped(s):
        return jax.vmap(lambda s: jfdi.simulate(model, s, config, det)[0], in_axes=-1)(s)

    counted = eqx.debug.assert_max_traces(run_vmapped, max_traces=1)
    return types.SimpleNamespace(
        single=jax.jit(lambda s: jfdi.simulate(model, s, config, det, True)),
        vmapped=jax.jit(counted),
        counted=counted,
    )


# -- noise --------------------------------------------------------------------------------------


def test_noise_reproducible_and_of_the_requested_sigma(model, short):
    sigma = np.array([1e-2, 2e-2, 5e-3, 1e-2, 3e-2])  # φ_a, p, φ_e, then y_Va, y_Ve
    faults = [F("b", 1.0, 0.5)]

    def run(seed, index=0):
        sc = jfdi.make_scenario(model, faults, noise=sigma, seed=seed, index=index)
        return jax.tree.map(np.asarray, short.single(sc))

    (s0, tr0), (s0b, tr0b), (s1, tr1), (_, tr2) = run(0), run(0), run(1), run(0, index=1)
    for k in tr0:
        np.testing.assert_array_equal(tr0[k], tr0b[k], err_msg=k)
    same = jax.tree.map(lambda a, b: np.array_equal(a, b, equal_nan=True), s0, s0b)
    assert jax.tree.all(same)
    # The plant does not see the noise; the measurements do.
    np.testing.assert_array_equal(tr0["x"], tr1["x"])
    for other in (tr1, tr2):
        assert not np.allclose(other["x_meas"], tr0["x_meas"])
        assert not np.allclose(other["y_meas"], tr0["y_meas"])
    assert float(s1.score) != float(s0.score)

    # σ per channel, zero mean, channels and samples independent: 20 scenarios pooled.
    noise = []
    for index in range(20):
        tr = tr2 if index == 1 else run(0, index)[1]
        y_true = np.asarray(model.output(jnp.asarray(tr["x"].T))).T  # outputs: no b
        noise.append(np.concatenate([tr["x_meas"] - tr["x"], tr["y_meas"] - y_true], axis=1))
    noise = np.stack(noise)  # (scenario, sample, channel)
    flat = noise.reshape(-1, len(sigma))
    std = flat.std(axis=0)
    np.testing.assert_allclose(std, sigma, rtol=0.1)
    assert np.all(np.abs(flat.mean(axis=0)) < 0.1 * sigma)
    corr = np.corrcoef(flat.T)
    assert np.max(np.abs(corr - np.eye(len(sigma)))) < 0.1
    lag1 = np.mean(noise[:, 1:] * noise[:, :-1], axis=(0, 1)) / std**2
    assert np.all(np.abs(lag1) < 0.1)
    across = np.mean(noise[1:] * noise[:-1], axis=(0, 1)) / std**2  # neighbouring indices
    assert np.all(np.abs(across) < 0.1)


# -- batches: vmap equals loop ------------------------------------------------------------------


def random_scenarios(model, seed: int, n: int = N_SCENARIOS) -> jfdi.Scenario:
    """``n`` single-fault scenarios (random parameter, abrupt or drift, value nominal ×
    U(0.5, 1.5), t0 ∈ [0.2, 0.8], t1 = t0 + U(0.05, 0.3), σ = 1e-3), on a trailing axis."""
    rng = np.random.default_rng(seed)
    names = model.parameter_names
    nominal = np.array([float(model.params[p]) for p in names])
    param = rng.integers(0, len(names), n)
    kind = rng.integers(0, 2, n)  # abrupt / drift
    value = nominal[param] * rng.uniform(0.5, 1.5, n)
    t0 = rng.uniform(0.2, 0.8, n)
    t1 = t0 + rng.uniform(0.05, 0.3, n)
    faults = jfdi.Faults(
        jnp.asarray(param)[None],
        jnp.asarray(kind)[None],
        jnp.asarray(value)[None],
        jnp.asarray(t0)[None],
        jnp.asarray(t1)[None],
        jnp.ones((1, n), bool),
    )
    nch = model.n_states + model.n_inputs
    return jfdi.Scenario(
        {p: jnp.full((n,), model.params[p]) for p in names},
        faults,
        jnp.full((nch, n), 1e-3),
        jfdi.scenario_keys(seed, jnp.arange(n)),
    )


def lane(tree, i):
    """Lane ``i`` of a states-major (trailing batch axis) pytree."""
    return jax.tree.map(lambda a: a[..., i], tree)


def assert_summaries_close(a, b, rtol=1e-10, atol=1e-11):
    # atol: R_d is a difference of ~100 J terms; reassociation leaves ~1e-14 J.
    for name in ("status", "score", "alarm", "crossings", "r_max", "x_max", "energy_in"):
        np.testing.assert_allclose(
            np.asarray(getattr(a, name)),
            np.asarray(getattr(b, name)),
            rtol=rtol,
            atol=atol,
            equal_nan=True,
            err_msg=name,
        )
    np.testing.assert_allclose(a.rd_final, b.rd_final, rtol=rtol, atol=atol, equal_nan=True)


def test_vmap_equals_loop_and_batched(model, short):
    scenarios = random_scenarios(model, 0)
    assert scenarios.faults.param.shape == (1, N_SCENARIOS)
    out = short.vmapped(scenarios)
    assert out.score.shape == (N_SCENARIOS,) and out.r_max.shape == (N_SCENARIOS, 3)
    assert np.all(np.asarray(out.status) == 0)
    assert np.all(np.isfinite(np.asarray(out.score)))
    n_alarms = int(np.sum(~np.isnan(np.asarray(out.alarm))))
    assert 0 < n_alarms < N_SCENARIOS  # a mix of detected and undetected scenarios

    rng = np.random.default_rng(1)
    for i in rng.choice(N_SCENARIOS, 20, replace=False):
        alone, _ = short.single(lane(scenarios, i))
        assert alone.score.shape == ()
        assert_summaries_close(jax.tree.map(lambda a, i=i: a[i], out), alone)

    # The states-major batched call (trailing batch axis, no vmap) gives the same numbers.
    states_major, _ = short.single(scenarios)
    assert states_major.r_max.shape == (3, N_SCENARIOS)
    assert_summaries_close(jax.tree.map(lambda a: jnp.moveaxis(a, 0, -1), out), states_major)

    # A second batch of the same shape reuses the compiled function (assert_max_traces).
    other = short.vmapped(random_scenarios(model, 7))
    assert not np.allclose(np.asarray(other.score), np.asarray(out.score))
    assert eqx.debug.get_num_traces(short.counted) == 1


SUBSTEP_CONFIG = dict(t_end=1.0, dt=1e-2, max_step=5e-3, noise=False)  # 2 RK4 substeps


def plant_alone_and_in_batch(model, neighbour):
    """A healthy lane's plant trajectory alone and batched (states-major) with ``neighbour``."""
    config = jfdi.SimConfig.make(**SUBSTEP_CONFIG)
    assert config.substeps == 2
    det = no_alarm_detector()
    healthy = jfdi.make_scenario(model)
    _, alone = simulate_jit(model, healthy, config, det, True)
    _, batch = simulate_jit(model, jfdi.stack_scenarios([healthy, neighbour]), config, det, True)
    return np.asarray(alone["x"]), np.asarray(batch["x"])[..., 0]


def test_batched_lane_equals_alone_with_substeps(model):
    # Neighbour with a fault instant on the sample grid (no interval is split).
    alone, batched = plant_alone_and_in_batch(model, jfdi.make_scenario(model, [F("b", 0.8, 0.5)]))
    np.testing.assert_allclose(batched, alone, rtol=1e-13, atol=0)


def test_batch_composition_does_not_change_a_lane(model):
    """A batch-mate's fault instant inside a sample interval splits that interval for the
    batch-mate only: this lane keeps its plain substeps (regression: the split used to be
    taken for the whole batch, changing other lanes at the 1e-10 level)."""
    alone, batched = plant_alone_and_in_batch(
        model, jfdi.make_scenario(model, [F("b", 0.8, 0.505)])
    )
    np.testing.assert_allclose(batched, alone, rtol=1e-13, atol=0)


# -- solver failure: a per-scenario status -----------------------------------------------------


def test_solver_failure_is_a_lane_status(model, short):
    """Lanes with absurd faults (J → 1e-9, RK4 unstable at dt = 10 ms; b → −1e4, negative
    damping) get status 1 and NaN numbers; the other lanes are what they are without them."""
    names = model.parameter_names
    scenarios = random_scenarios(model, 3)
    bad = {10: ("J", 1e-9), 11: ("b", -1e4)}
    faults = scenarios.faults
    for i, (p, v) in bad.items():
        faults = eqx.tree_at(
            lambda f: (f.param, f.kind, f.value, f.t0),
            faults,
            (
                faults.param.at[0, i].set(names.index(p)),
                faults.kind.at[0, i].set(0),
                faults.value.at[0, i].set(v),
                faults.t0.at[0, i].set(0.2),
            ),
        )
    broken = eqx.tree_at(lambda s: s.faults, scenarios, faults)

    for summary in (short.single(broken)[0], short.vmapped(broken)):
        status = np.asarray(summary.status).reshape(-1)
        assert status.shape == (N_SCENARIOS,)
        assert set(np.nonzero(status)[0]) == set(bad)
        assert np.all(status[list(bad)] == 1)
        score = np.asarray(summary.score)
        assert np.all(np.isnan(score[list(bad)]))
        assert np.isfinite(np.delete(score, list(bad))).all()
        for name in ("alarm", "energy_in", "rd_final"):
            assert np.all(np.isnan(np.asarray(getattr(summary, name))[list(bad)])), name
    assert jfdi._simulate.status.STATUS[1] == "non-finite state"

    # The healthy lanes are untouched by their neighbours blowing up.
    ref, _ = short.single(scenarios)
    got, traj = short.single(broken)
    keep = np.delete(np.arange(N_SCENARIOS), list(bad))
    assert_summaries_close(lane(got, keep), lane(ref, keep))
    assert not np.all(np.isfinite(np.asarray(traj["x"])[-1][:, list(bad)]))


def test_run_single_reports_non_finite_state(model):
    """J → 1e-9 with 10 ms RK4 steps: the plant blows up; run_single says so."""
    run = jfdi.run_single(model, [F("J", 1e-9, 0.5), DRIFT_LA], **COARSE)
    assert run.status == "non-finite state"
    assert np.isnan(run.trajectory["x"][-1]).any()
    assert np.all(np.isfinite(run.trajectory["x"][run.trajectory["t"] <= 0.5]))


# -- the CLI ------------------------------------------------------------------------------------

CLI_BASE = ["simulate", "dc_motor", "--t-end", "1", "--dt", "0.01"]

BAD_CLI = {
    "unknown_parameter": ["--fault", "x=1@0.5"],
    "onset_after_horizon": ["--fault", "b=1@1.5"],
    "onset_negative": ["--fault", "b=1@-0.1"],
    "drift_t1_equals_t0": ["--fault", "b=1@0.5:0.5"],
    "drift_t1_before_t0": ["--fault", "b=1@0.5:0.3"],
    "dt_zero": ["--dt", "0"],
    "dt_negative": ["--dt=-0.01"],
    "dt_above_horizon": ["--dt", "2"],
    "negative_noise": ["--noise=-0.1"],
    "nan_fault_value": ["--fault", "b=nan@0.5"],
    "inf_horizon": ["--t-end", "inf"],
    "nan_onset": ["--fault", "b=1@nan"],
}


# Each subprocess pays for importing JAX: every case in-process through ``main`` (which is all
# the process runs), and a representative few as real processes, in parallel with a valid run.
SUBPROCESS_CASES = ["unknown_parameter", "nan_fault_value"]


def bad_args(case, tmp_path):
    # A later --dt/--t-end overrides the base one (argparse keeps the last).
    return [*CLI_BASE, *BAD_CLI[case], "--out", str(tmp_path / f"{case}.csv")]


@pytest.mark.parametrize("case", list(BAD_CLI))
def test_cli_bad_input_in_process(case, tmp_path, capsys):
    from jfdi._cli import main

    assert main(bad_args(case, tmp_path)) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jfdi: error:"), err
    assert out == ""
    assert list(tmp_path.iterdir()) == []


def test_cli_subprocess(tmp_path):
    """The real ``jfdi simulate`` process: bad input → exit 2, one stderr line, no traceback,
    no file; a valid run's CSV and report."""
    good = tmp_path / "good.csv"
    # 101 samples at dt = 1 ms (not 1 s at 10 ms: with the default max_step of 1 ms that is
    # 10 RK4 substeps per sample, whose compile currently takes minutes).
    valid = ["simulate", "dc_motor", "--t-end", "0.1", "--dt", "0.001", "--fault", "Ra=1.3@0.05"]
    jobs = {"good": [*valid, "--out", str(good)]}
    jobs.update({case: bad_args(case, tmp_path) for case in SUBPROCESS_CASES})
    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        futures = {c: pool.submit(run_cli, *a) for c, a in jobs.items()}
        results = {c: f.result() for c, f in futures.items()}

    for case in SUBPROCESS_CASES:
        r = results[case]
        assert r.returncode == 2, (case, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("jfdi: error:"), (case, r.stderr)
        assert "Traceback" not in r.stderr + r.stdout, case
        assert list(tmp_path.glob(f"{case}*")) == [], case

    r = results["good"]
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert "alarm at t =" in r.stdout
    assert "isolated class: {Ra}" in r.stdout
    with good.open() as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], np.array(rows[1:], float)
    assert header[:8] == ["t", "phi_a", "p", "phi_e", "R_d", "r_phi_a", "r_p", "r_phi_e"]
    assert len(set(header)) == len(header)
    assert data.shape == (101, len(header))
    np.testing.assert_allclose(data[:, 0], np.arange(101) * 0.001, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(data))
    rd = data[:, header.index("R_d")]
    before = data[:, 0] < 0.05
    assert np.max(np.abs(rd[before])) < 1e-5 < 1e-2 < rd[-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.csv"]  # no temporary left


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_lane_normals_are_standard_normal(dtype):
    # Many lanes × samples × channels against the normal CDF (KS), plus the first moments and
    # the polynomial sine/cosine against numpy's.
    from jfdi._scenario.noise import _sincos_2pi, normal_lanes

    keys = jfdi.scenario_keys(3, np.arange(4096))
    z = (
        np.stack([np.stack(normal_lanes(keys, k, 5, dtype)) for k in range(10)])
        .ravel()
        .astype(np.float64)
    )
    assert abs(z.mean()) < 5 / np.sqrt(z.size)
    assert abs(z.var() - 1) < 5 * np.sqrt(2 / z.size)
    assert scipy.stats.kstest(z, "norm").pvalue > 1e-3
    u = np.linspace(0, 1, 100_001)
    s, c = (np.asarray(v, np.float64) for v in _sincos_2pi(jnp.asarray(u, dtype), dtype))
    uu = np.asarray(jnp.asarray(u, dtype), np.float64)
    tol = 2e-7 if dtype == "float32" else 2e-15
    np.testing.assert_allclose(s, np.sin(2 * np.pi * uu), rtol=0, atol=tol)
    np.testing.assert_allclose(c, np.cos(2 * np.pi * uu), rtol=0, atol=tol)


@hypothesis.given(
    bits=hypothesis.strategies.lists(
        hypothesis.strategies.integers(0, 2**32 - 1), min_size=1, max_size=7 * 4
    ),
    count=hypothesis.strategies.integers(1, 7),
)
@hypothesis.settings(max_examples=60, deadline=None)
def test_pack_pairs_round_trip_any_float32_bits(bits, count):
    # Any float32 bit patterns (NaN payloads, infinities, −0, subnormals) and any number of
    # arrays come back exactly, in order; float64 lists pass through untouched.
    from jfdi._scenario.pack import pack_pairs, unpack_pairs

    words = np.resize(np.asarray(bits, np.uint32), (count, 4))
    vs = [jnp.asarray(w.view(np.float32)) for w in words]
    packed = pack_pairs(vs, jnp.float32)
    assert len(packed) == (count + 1) // 2
    got = np.stack([np.asarray(v) for v in unpack_pairs(packed, jnp.float32)])
    np.testing.assert_array_equal(got.view(np.uint32), words)
    v64 = [jnp.asarray(w.astype(np.float64)) for w in words]
    assert all(a is b for a, b in zip(pack_pairs(v64, jnp.float64), v64, strict=True))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("n", [1, 2, 5])
def test_packed_normals_round_trip_bit_for_bit(dtype, n):
    # The engine carries the normals packed (two float32 per uint64); what it reads back
    # must be exactly the normals, so results do not depend on the carried form.
    from jfdi._scenario.noise import normal_lanes, packed_normals, unpack_normals

    keys = jfdi.scenario_keys(5, np.arange(300))
    for step in (0, 1, 977):
        packed = packed_normals(keys, step, n, dtype)
        assert len(packed) == ((n + 1) // 2 if dtype == "float32" else n)
        if dtype == "float32" and n > 1:
            assert packed[0].dtype == jnp.uint64
        got = np.stack(unpack_normals(packed, n, dtype))
        want = np.stack(normal_lanes(keys, step, n, dtype))
        assert got.dtype == want.dtype == np.dtype(dtype) and got.shape == (n, 300)
        np.testing.assert_array_equal(got.view(np.uint8), want.view(np.uint8))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_event_flags_cover_every_interval_with_an_instant(dtype):
    # The loop branches on precomputed flags; every interval the exact in-loop test
    # (e > t) & (e < t + dt) finds an instant in must be flagged, also next to samples.
    from jfdi._plant.events import event_steps as _event_steps

    config = jfdi.SimConfig.make(2.0, 1e-3, dtype=dtype)
    rng = np.random.default_rng(0)
    k = rng.integers(1, 2000, 300)
    e = np.concatenate([rng.uniform(0, 2.0, 700), k * 1e-3, k * 1e-3 + 1e-12, k * 1e-3 - 1e-12])
    e = np.concatenate([e, [-1.0, 0.0, 2.0, 5.0]]).reshape(2, -1)  # inactive, edges
    events = jnp.asarray(e, dtype)
    dt = jnp.asarray(config.dt, dtype)
    flags = np.asarray(_event_steps(events, dt, config))
    t = (jnp.arange(1, config.n_steps + 1) - 1).astype(dtype) * dt
    inside = np.asarray(
        jnp.any(
            (events.reshape(-1)[None] > t[:, None])
            & (events.reshape(-1)[None] < (t + dt)[:, None]),
            axis=1,
        )
    )
    assert np.all(flags[inside])
    assert flags.sum() <= 2 * inside.sum() + 10  # and not much more
