"""The plant (jfdi._plant: fused RK4 with event splits, diffrax adaptive) inside ``simulate``
and ``run_single``: the faulty DC motor's states, an abrupt fault off the sample grid and a
drift fault, at fine and coarse samples.

Reference: scipy's DOP853 (rtol 1e-10) on the paper's Eq. 9, integrated piecewise between
the fault instants; states agree to 1e-6 relative.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ABRUPT_B, COARSE, DRIFT_LA, DT, NOMINAL, T_END, no_alarm_detector, simulate_jit
from scipy.integrate import solve_ivp

import jfdi

# -- an independent reference: scipy on Eq. 9 --------------------------------------------------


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


# -- the plant against it ----------------------------------------------------------------------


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
