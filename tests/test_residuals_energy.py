"""The energy residual R_d (jfdi._residuals.energy) in single runs of the DC motor: its growth
after a dissipative fault, and its fault-free floor.

References: the closed form ∫ Δθ·(x_i/θ_storage)² dτ of the extra dissipation, integrated by
scipy's Simpson rule on the plant's own states; the supplied energy ∫|yᵀu| (scipy trapezoid)
as the scale of the numerical floor.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import DT, NOMINAL, T_END, F, no_alarm_detector, simulate_jit, supplied_energy
from scipy.integrate import cumulative_simpson

import jfdi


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
