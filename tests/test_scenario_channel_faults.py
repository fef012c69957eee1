"""Sensor and actuator faults (issue 15): the specs and their refusals, each mode's injection
against its closed form, R_d's response as Eq. 8 predicts, and the structural signatures
against simulated faults.

References: closed forms (a biased reading is the true one plus the bias; a gain multiplies;
a drift ramps from 0 at T0 to its value at T1; a stuck signal keeps its onset value; a
noise fault scales the noise); Eq. 8 by hand: with exact measurements, dR_d/dt = yᵀ(u_cmd −
u_plant) for an actuator fault, and w·ṗ for a frozen speed reading (H sees a constant p).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import jfdi
from jfdi._plant.channel_faults import ActuatorFaultPart
from jfdi._scenario.faults import FaultSpec, check_faults, make_channel_faults

T, DT = 3.0, 1e-3


def run(model, *specs, noise=0.0, seed=0, t_end=T, dt=DT):
    faults = [FaultSpec.parse(s) for s in specs]
    return jfdi.run_single(
        model,
        faults,
        t_end=t_end,
        dt=dt,
        noise=noise,
        seed=seed,
        threshold=1e9,
        iso_thresholds=1e9,
    ).trajectory


@pytest.fixture(scope="module")
def motor():
    return jfdi.load_model("dc_motor")


@pytest.fixture(scope="module")
def drive():
    return jfdi.load_model("dc_motor_drive")


# -- specs ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, spec",
    [
        ("w:bias=0.05@4", FaultSpec("w", 0.05, 4.0, None, "bias")),
        ("Va:gain=-0.3@2:5", FaultSpec("Va", -0.3, 2.0, 5.0, "gain")),
        ("w:stuck@4", FaultSpec("w", 0.0, 4.0, None, "stuck")),
        ("b=1.0@3.5", FaultSpec("b", 1.0, 3.5)),
    ],
)
def test_spec_round_trip(text, spec):
    assert FaultSpec.parse(text) == spec
    assert FaultSpec.parse(str(spec)) == spec


@pytest.mark.parametrize(
    "text, words",
    [
        ("w:foo=1@2", "unknown mode 'foo'"),
        ("w:stuck@1:2", "stuck has no drift form"),
        ("w:stuck=1@1", "stuck takes no value"),
        ("w:bias@1", "needs a value"),
        ("w:bias=x@1", "must be numbers"),
    ],
)
def test_bad_specs_rejected(text, words):
    with pytest.raises(jfdi.JfdiInputError, match=words):
        FaultSpec.parse(text)


@pytest.mark.parametrize(
    "text, words",
    [
        ("zz:bias=1@1", "unknown sensor or actuator 'zz'"),
        ("Va:bias=1@1", "does not fit actuator 'Va'"),
        ("w:offset=1@1", "does not fit sensor 'w'"),
        ("w:gain=-1.5@1", "must be >= -1"),
        ("w:bias=1@9", "outside"),
    ],
)
def test_specs_checked_against_model(text, words):
    model = jfdi.load_model("dc_motor_sensed")
    with pytest.raises(jfdi.JfdiInputError, match=words) as e:
        check_faults(model, [FaultSpec.parse(text)], 5.0, where="--fault")
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("spec", ["w:foo=1@1", "w:stuck@1:2", "Va:bias=1@1", "zz:gain=1@1"])
def test_cli_refuses_bad_channel_faults(spec, tmp_path, capsys):
    from jfdi._cli import main

    out = tmp_path / "o.csv"
    args = ["simulate", "dc_motor_sensed", "--t-end", "2", "--dt", "0.01", "--fault", spec]
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jfdi: error:")
    assert not out.exists()


# -- sensor injection: closed forms ---------------------------------------------------------


def test_sensor_modes_closed_form(motor):
    t = np.arange(round(T / DT) + 1) * DT
    after = t >= 1.0
    tr = run(motor, "p:bias=0.05@1")
    np.testing.assert_allclose(
        tr["x_meas"][:, 1] - tr["x"][:, 1], np.where(after, 0.05, 0.0), atol=1e-12
    )
    np.testing.assert_array_equal(tr["x_meas"][:, 0], tr["x"][:, 0])
    tr = run(motor, "p:gain=0.1@1")
    np.testing.assert_allclose(
        tr["x_meas"][:, 1], tr["x"][:, 1] * np.where(after, 1.1, 1.0), rtol=1e-13
    )
    # Drift: the bias ramps from 0 at T0 to its value at T1, then stays.
    tr = run(motor, "y_Va:bias=0.2@1:2")
    ramp = 0.2 * np.clip(t - 1.0, 0.0, 1.0)
    healthy = run(motor)
    np.testing.assert_allclose(tr["y_meas"][:, 0] - healthy["y_meas"][:, 0], ramp, atol=1e-12)
    for when, value in ((1.0, 0.0), (1.5, 0.1), (2.0, 0.2), (2.5, 0.2)):
        k = round(when / DT)
        assert tr["y_meas"][k, 0] - healthy["y_meas"][k, 0] == pytest.approx(value, abs=1e-12)
    # Stuck: the reading keeps its value at the onset.
    tr = run(motor, "p:stuck@1")
    k0 = round(1.0 / DT)
    np.testing.assert_array_equal(tr["x_meas"][k0:, 1], tr["x"][k0, 1])
    np.testing.assert_array_equal(tr["x_meas"][:k0, 1], tr["x"][:k0, 1])
    assert np.ptp(tr["x"][k0:, 1]) > 0.1  # while the plant's state moves on


def test_noise_mode_scales_sigma(motor):
    healthy = run(motor, noise=0.01, seed=3)
    tr = run(motor, "phi_a:noise=1.0@1", noise=0.01, seed=3)
    k0 = round(1.0 / DT)
    e_h = healthy["x_meas"][:, 0] - healthy["x"][:, 0]
    e_f = tr["x_meas"][:, 0] - tr["x"][:, 0]
    np.testing.assert_allclose(e_f[:k0], e_h[:k0], atol=1e-15)
    np.testing.assert_allclose(e_f[k0:], 2 * e_h[k0:], rtol=1e-9, atol=1e-15)


def test_sensed_reading_bias(drive):
    tr = run(drive, "w:bias=0.3@1")
    J = float(drive.params["J"])
    w_true = tr["x"][:, 1] / J
    t = np.arange(len(w_true)) * DT
    np.testing.assert_allclose(
        tr["readings"][:, 2] - w_true, np.where(t >= 1, 0.3, 0.0), atol=1e-12
    )


# -- actuator injection ---------------------------------------------------------------------


def test_actuator_modes_closed_form(drive):
    def inputs(spec, t):
        act = make_channel_faults(drive, [FaultSpec.parse(spec)])[1]
        part = ActuatorFaultPart.of(act, drive, jnp.float64)
        u = [drive.inputs(jnp.asarray(t))[k] for k in range(drive.n_inputs)]
        return np.asarray(part.apply(u, jnp.asarray(t))[0]), np.asarray(u[0])

    t = np.linspace(0.0, 3.0, 301)
    got, va = inputs("Va:gain=-0.3@1:2", t)
    np.testing.assert_allclose(got, va * (1 - 0.3 * np.clip(t - 1, 0, 1)), rtol=1e-14)
    got, va = inputs("Va:offset=2@1", t)
    np.testing.assert_allclose(got, va + np.where(t >= 1, 2.0, 0.0), rtol=1e-14)
    got, va = inputs("Va:stuck@1.2", t)
    frozen = 12 + 4 * np.sin(np.pi * 1.2)
    np.testing.assert_allclose(got[t >= 1.2], frozen, rtol=1e-14)  # constant after the onset
    np.testing.assert_array_equal(got[t < 1.2], va[t < 1.2])


def test_actuator_offset_is_a_changed_source(motor):
    """The plant with Va offset by 1 V from t = 0 is the plant of a 13 V source, while the
    detector still reads the commanded 12 V."""
    tr = run(motor, "Va:offset=1@0")
    value = motor.sources.value.at[0].set(13.0)
    import equinox as eqx

    ref = run(eqx.tree_at(lambda m: m.sources.value, motor, value))
    np.testing.assert_allclose(tr["x"], ref["x"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tr["u"][:, 0], 12.0)


# -- Eq. 8: R_d's response right after the onset ----------------------------------------------


def test_rd_stuck_actuator_eq8(drive):
    """Va stuck at t0 = 2 s (where Va = 12 + 4 sin(πt) rises fastest, dVa/dt = 4π): the plant
    keeps 12 V while the detector reads the rising command, so dR_d/dt = i_a·(Va_cmd − Va_0)
    ≈ i_a(t0)·4π·τ: positive, and R_d(t0 + τ) − R_d(t0) ≈ i_a(t0)·4π·τ²/2."""
    tr = run(drive, "Va:stuck@2", t_end=2.2)
    k0 = round(2.0 / DT)
    assert abs(tr["R_d"][k0]) < 1e-6
    ia0 = tr["readings"][k0, 0]
    for tau in (0.02, 0.05):
        k = k0 + round(tau / DT)
        expect = ia0 * 4 * np.pi * tau**2 / 2
        assert tr["R_d"][k] - tr["R_d"][k0] == pytest.approx(expect, rel=0.05)
    slope = np.diff(tr["R_d"][k0 : k0 + 50]) / DT
    assert np.all(slope[1:] > 0)


def test_rd_frozen_speed_sensor_eq8(drive):
    """The speed reading frozen at t0 = 1 s (the rotor still accelerating): H computed on the
    rebuilt states sees a constant p, so dR_d/dt = w(t0)·ṗ(t0) (> 0 while it speeds up)."""
    tr = run(drive, "w:stuck@1")  # the horizon of the other sensor-fault runs: one program
    k0 = round(1.0 / DT)
    J = float(drive.params["J"])
    p = tr["x"][:, 1]
    pdot = (p[k0 + 1] - p[k0 - 1]) / (2 * DT)
    expect = p[k0] / J * pdot
    assert expect > 1.0
    m = 10
    slope = (tr["R_d"][k0 + m] - tr["R_d"][k0]) / (m * DT)
    assert slope == pytest.approx(expect, rel=0.03)
    assert abs(tr["R_d"][k0]) < 1e-6


# -- signatures: structure against simulation ------------------------------------------------


def _lit(tr, healthy, key, names):
    peak = np.abs(tr[key]).max(axis=0)
    floor = np.abs(healthy[key]).max(axis=0)
    return sorted(n for n, a, b in zip(names, peak, floor, strict=True) if a > 100 * b + 1e-7)


@pytest.mark.parametrize("kind", ["sensor", "actuator"])
def test_signatures_against_simulation(drive, kind):
    table = jfdi.isolation_table(drive)
    faults = table.sensor_faults if kind == "sensor" else table.actuator_faults
    assert set(faults) == (set(drive.detector_names) if kind == "sensor" else {"Va", "Ve"})
    from jfdi._bondgraph.arrs import derive_arrs

    arrs = derive_arrs(drive.graph).names
    states = [f"r_{s}" for s in drive.state_names]
    healthy = run(drive, t_end=2.0, dt=2e-3)
    for name, sig in faults.items():
        spec = f"{name}:bias=0.05@1" if kind == "sensor" else f"{name}:gain=-0.2@1"
        tr = run(drive, spec, t_end=2.0, dt=2e-3)
        assert _lit(tr, healthy, "r", states) == sig["state"], name
        assert _lit(tr, healthy, "arr", list(arrs)) == sig["arr"], name
        hit = np.abs(tr["R_d"]).max() > 100 * np.abs(healthy["R_d"]).max() + 1e-7
        assert hit == (sig["energy"] == ["R_d"]), name


def test_single_run_names_channel_fault_classes(drive):
    """A run with a sensor or actuator fault is isolated over every fault kind: a weakened
    supply lands in Va's class (shared with Ra: the same state residual)."""
    spec = [FaultSpec.parse("Va:gain=-0.2@1")]
    run = jfdi.run_single(drive, spec, t_end=2.0, dt=2e-3)
    assert run.detected and run.isolated == frozenset({"Ra", "Va"})
