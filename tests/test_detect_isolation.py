"""Fault isolation in single runs (jfdi._detect.isolation with the state residuals of
jfdi._residuals.state): each DC motor fault isolates to its Table I class, a gyrator fault is
power-conserving (no energetic alarm, its residual pattern still right), and the parallel
form spreads a fault through the coupling.

References: the paper's Table I classes (written out), the supplied energy ∫|yᵀu| as the
scale of R_d's floor, and the measured form's residuals on the same plant.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import DT, NOMINAL, T_END, F, supplied_energy

import jfdi

TABLE_I_FAULTS = ["Ra", "Re", "b", "La", "J", "Le"]


EXPECTED_CLASS = {
    "Ra": {"Ra"},
    "Re": {"Re", "Le"},
    "b": {"b"},
    "La": {"J", "La", "k"},
    "J": {"J", "La", "k"},
    "Le": {"Re", "Le"},
}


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
