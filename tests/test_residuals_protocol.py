"""The residual-family protocol (jfdi._residuals.protocol: init / step / value): the energy
family R_d and the measured state family stepped by hand over a run's recorded measurements.

Reference: the R_d and state residuals ``simulate`` itself records for the same run.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jfdi
from jfdi._residuals.energy import EnergyResidual
from jfdi._residuals.protocol import nominal_sample
from jfdi._residuals.state import MeasuredResidual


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
