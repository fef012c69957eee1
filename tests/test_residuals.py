"""Residual families and their shared quadrature accumulator (jfdi._residuals).

Covers: the accumulator against a closed-form integral (trapezoid O(dt²), with the
Euler–Maclaurin end correction O(dt⁴)), and the energy and state families' protocol
(init / step / value) driven by hand over simulate's own measurements, matching simulate.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jfdi
from jfdi._residuals.energy import EnergyResidual
from jfdi._residuals.protocol import nominal_sample
from jfdi._residuals.quadrature import Quadrature
from jfdi._residuals.state import MeasuredResidual


def integrate(v, dt, corrected):
    """∫₀^{N·dt} of the samples ``v`` by the accumulator, as a residual uses it."""
    q = Quadrature.start(jnp.asarray(v[0]), corrected)
    total = jnp.asarray(0.0)
    out = 0.0
    for k in range(1, len(v)):
        total = total + q.increment(v[k], dt)
        q, correction = q.advance(v[k], dt, float(k == 1), float(k == 2))
        out = total if correction is None else total - correction
    return float(out)


@pytest.mark.parametrize("corrected, order", [(False, 2), (True, 4)])
def test_quadrature_order_against_closed_form(corrected, order):
    # ∫₀¹ e^t sin 3t dt in closed form; the error shrinks as dt^order.
    def g(t):
        return np.exp(t) * np.sin(3 * t)

    exact = (np.exp(1.0) * (np.sin(3.0) - 3 * np.cos(3.0)) + 3) / 10
    errors = []
    for n in (50, 100, 200):
        t = np.linspace(0.0, 1.0, n + 1)
        errors.append(abs(integrate(g(t), 1.0 / n, corrected) - exact))
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(rates > order - 0.2), (errors, rates)
    if corrected:
        assert errors[-1] < 1e-8


def test_restart_sets_start_derivative_to_backward_difference():
    # A restart at k makes the correction zero there (start derivative = current one).
    v = jnp.asarray([0.0, 1.0, 4.0, 9.0, 16.0])
    q = Quadrature.start(v[0], True)
    for k in range(1, 4):
        q, _ = q.advance(v[k], 0.1, float(k == 1), float(k == 2))
    _, correction = q.advance(v[4], 0.1, 0.0, 0.0, restart=1.0)
    assert float(correction) == 0.0


@pytest.fixture(scope="module")
def run():
    model = jfdi.load_model("dc_motor")
    scenario = jfdi.make_scenario(model, [jfdi.FaultSpec("Ra", 1.5, 0.0215)], noise=1e-3, seed=3)
    config = jfdi.SimConfig.make(0.06, 1e-3)
    detector = jfdi.Detector(jnp.asarray(np.inf), jnp.zeros(0), window=20)
    _, traj = eqx.filter_jit(jfdi.simulate)(model, scenario, config, detector, True)
    return model, config, traj


def by_hand(family, model, config, traj):
    """A family's ``value`` at every sample, stepping it over the recorded measurements."""
    dt = jnp.asarray(config.dt)
    nominal = dict(model.params)

    def sample(k):
        lanes = [list(jnp.asarray(traj[name][k])) for name in ("x_meas", "y_meas", "u")]
        x_prev = list(jnp.asarray(traj["x_meas"][max(int(k) - 1, 0)]))
        return nominal_sample(model, nominal, k * dt, *lanes, x_prev)

    step = eqx.filter_jit(family.step)
    state = family.init(sample(jnp.asarray(0, jnp.int32)))
    values = [family.value(state)]
    for k in range(1, config.n_steps + 1):
        kk = jnp.asarray(k, jnp.int32)
        state = step(state, sample(kk), kk)
        values.append(family.value(state))
    return values


def test_energy_family_by_hand_matches_simulate(run):
    model, config, traj = run
    family = EnergyResidual(model, dict(model.params), jnp.asarray(config.dt), None, (), True)
    rd = np.asarray(by_hand(family, model, config, traj))
    np.testing.assert_allclose(rd, traj["R_d"], rtol=1e-12, atol=1e-15)
    assert np.max(np.abs(rd)) > 1e-6  # the fault shows


def test_measured_state_family_by_hand_matches_simulate(run):
    model, config, traj = run
    family = MeasuredResidual(jnp.asarray(config.dt), (), 20, True)
    r = np.stack([np.stack(v) for v in by_hand(family, model, config, traj)])
    np.testing.assert_allclose(r, traj["r"], rtol=1e-12, atol=1e-15)
