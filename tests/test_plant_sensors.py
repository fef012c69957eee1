"""The measurement model of sensed models (jfdi._plant.measure with detectors, and the loop
around it): readings of the true plant, per-detector noise, states rebuilt with the nominal
parameters, R_d "from sensors", a pipeline without the energy and state families, and the
``jfdi simulate`` columns.

References: the plant's own states through the constitutive laws with the true parameters
(i_a = φ_a/L_a, p = V/C); the same scenario on the model without detectors (its R_d, its
plant trajectory); finite differences of a recorded reading; the noise-free run.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jfdi
from jfdi._residuals.protocol import nominal_sample
from jfdi._resources import read_builtin
from jfdi._simulate.status import STATUS

sim = eqx.filter_jit(jfdi.simulate)
DT = 0.01
CONFIG = jfdi.SimConfig.make(1.0, DT)
NOISY = jfdi.SimConfig.make(1.0, DT, noise=True)
DETECTOR = jfdi.Detector(jnp.asarray(1.0), jnp.zeros(0), window=25)


def run(model, faults=(), noise=0.0, config=CONFIG, seed=0):
    scenario = jfdi.make_scenario(model, faults, noise=noise, seed=seed)
    summary, traj = sim(model, scenario, config, DETECTOR, True)
    return summary, {k: np.asarray(v) for k, v in traj.items()}


@pytest.fixture(scope="module")
def motors():
    return jfdi.load_model("dc_motor"), jfdi.load_model("dc_motor_sensed")


def test_detectors_change_no_dynamics_and_rd_from_sensors(motors):
    """The same fault on the motor with and without its three detectors: the plant's states
    agree exactly, and R_d and the state residuals on the states rebuilt from the sensors
    (φ = L·i, p = J·ω) agree with those on the measured states (a b fault: no L, J fault, so
    the round trip i = φ/L, φ = L·i is exact to rounding)."""
    plain, sensed = motors
    fault = [jfdi.FaultSpec("b", 1.0, 0.405)]
    s0, t0 = run(plain, fault)
    s1, t1 = run(sensed, fault)
    np.testing.assert_array_equal(t0["x"], t1["x"])
    assert t0["readings"].shape == (101, 0) and t1["readings"].shape == (101, 3)
    scale = np.max(np.abs(t0["R_d"]))
    assert scale > 0.1  # the fault shows
    np.testing.assert_allclose(t1["R_d"], t0["R_d"], rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(t1["r"], t0["r"], rtol=0, atol=1e-9 * np.max(np.abs(t0["r"])))
    np.testing.assert_allclose(t1["x_meas"], t0["x_meas"], rtol=1e-12, atol=1e-12)
    assert int(s1.status) == 0 and math.isclose(float(s1.score), float(s0.score), rel_tol=1e-9)


def test_readings_are_the_true_plants_variables(motors):
    """After an La fault the armature current sensor reads φ_a/La_true; the states rebuilt
    with the nominal La are then not the plant's."""
    _, sensed = motors
    _, tr = run(sensed, [jfdi.FaultSpec("La", 0.8, 0.405)])
    t, x, r = tr["t"], tr["x"], tr["readings"]
    la = np.where(t >= 0.405, 0.8, 0.5)
    np.testing.assert_allclose(r[:, 0], x[:, 0] / la, rtol=1e-13, atol=1e-15)  # ia
    np.testing.assert_allclose(r[:, 1], x[:, 2] / 5.0, rtol=1e-13, atol=1e-15)  # ie
    np.testing.assert_allclose(r[:, 2], x[:, 1] / 0.5, rtol=1e-13, atol=1e-15)  # w
    np.testing.assert_allclose(tr["x_meas"][:, 0], 0.5 * r[:, 0], rtol=1e-15)
    late = t > 0.5
    assert np.all(np.abs(tr["x_meas"][late, 0] - x[late, 0]) > 1e-3)


def test_effort_readings_and_no_families_without_every_state():
    """Level sensors on tanks 1 and 3 read p = V/C_true; the middle tank is not determined,
    so there is no R_d nor state residual: NaN reductions, status ok, the readings kept."""
    model = jfdi.load_model("three_tank_sensed")
    summary, tr = run(model, [jfdi.FaultSpec("C1", 3.0, 0.405)], noise=0.0)
    t, x, r = tr["t"], tr["x"], tr["readings"]
    c1 = np.where(t >= 0.405, 3.0, 2.0)
    np.testing.assert_allclose(r[:, 0], x[:, 0] / c1, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(r[:, 1], x[:, 2] / 1.0, rtol=1e-13, atol=1e-15)
    assert {"R_d", "r", "x_H"}.isdisjoint(tr) and tr["x_meas"].shape == (101, 0)
    assert int(summary.status) == 0
    for v in (summary.score, summary.alarm, summary.energy_in, summary.rd_final):
        assert np.isnan(v)
    assert summary.r_max.shape == summary.x_max.shape == (3,)
    assert np.all(np.isnan(summary.r_max)) and np.all(np.isnan(summary.x_max))
    # A reading that overflows still fails the scenario (its measurement).
    bad = jfdi.make_scenario(model, ())
    bad = eqx.tree_at(lambda s: s.sigma, bad, jnp.asarray([np.inf, 0.0]))
    s, _ = sim(model, bad, NOISY, DETECTOR)
    assert STATUS[int(s.status)] == "non-finite measurement"


def accelerometer():
    """A mass m = 2 on a damper b = 0.3, pushed by a sine force: speed and acceleration."""
    bg = jfdi.BondGraph("mass")
    bg.add("F", "Se", signal="sine", value=1.0, amplitude=0.5, frequency=1.5)
    bg.add("s", "1").add("m", "I", 2.0, state="p").add("b", "R", 0.3)
    bg.add("v", "Df").add("a", "Df", derivative=True)
    for pair in (("F", "s"), ("s", "m"), ("s", "b"), ("s", "v"), ("s", "a")):
        bg.bond(*pair)
    return bg.to_model()


def test_derivative_detector_in_the_loop_is_the_flows_rate():
    """The accelerometer's reading against the central difference of the speed readings (and
    the closed form v̇ = (F(t) − b·v)/m), along a run with a b fault."""
    model = accelerometer()
    config = jfdi.SimConfig.make(1.0, 1e-3)
    _, tr = run(model, [jfdi.FaultSpec("b", 0.9, 0.4005)], config=config)
    t, (a, v) = tr["t"], tr["readings"].T
    fd = (v[2:] - v[:-2]) / (2e-3)
    inner = np.abs(t[1:-1] - 0.4005) > 2e-3  # not across the fault's jump of v̇
    np.testing.assert_allclose(a[1:-1][inner], fd[inner], rtol=0, atol=1e-4)  # O(dt²)
    b = np.where(t >= 0.4005, 0.9, 0.3)
    force = 1.0 + 0.5 * np.sin(2 * np.pi * 1.5 * t)
    np.testing.assert_allclose(a, (force - b * v) / 2.0, rtol=1e-12, atol=1e-14)


def test_noise_factor_scales_each_channel(motors, tmp_path):
    """σ·factor per detector: the deviations from the noise-free readings scale exactly with
    the factor (the same normals), and their spread is σ·factor."""
    _, sensed = motors
    text = read_builtin("jfdi.models", "dc_motor_sensed")
    text = text.replace("noise = 1.0", "noise = 3.0")
    path = tmp_path / "m.toml"
    path.write_text(text, "utf-8")
    loud = jfdi.load_model(str(path))
    assert loud.detector_noise == (1.0, 1.0, 3.0)
    config = jfdi.SimConfig.make(10.0, DT, noise=True)
    quiet_config = jfdi.SimConfig.make(10.0, DT)
    _, clean = run(sensed, config=quiet_config)
    _, one = run(sensed, noise=1e-3, config=config, seed=4)
    _, three = run(loud, noise=1e-3, config=config, seed=4)
    # Deviations ~1e-3 of readings ~10: equal to the rounding of the readings (1e-13).
    d1 = one["readings"] - clean["readings"]
    d3 = three["readings"] - clean["readings"]
    np.testing.assert_allclose(d3[:, :2], d1[:, :2], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(d3[:, 2], 3 * d1[:, 2], rtol=1e-9, atol=1e-13)
    sd = d3.std(axis=0)
    np.testing.assert_allclose(sd, [1e-3, 1e-3, 3e-3], rtol=0.06)
    # The per-detector form: σ per channel as given.
    s = jfdi.make_scenario(loud, (), noise=[1.0, 2.0, 4.0])
    np.testing.assert_array_equal(s.sigma, [1.0, 2.0, 4.0])
    np.testing.assert_array_equal(jfdi.make_scenario(loud, (), noise=0.5).sigma, [0.5, 0.5, 1.5])
    with pytest.raises(jfdi.JfdiInputError, match="one σ per detector"):
        jfdi.make_scenario(loud, (), noise=[1.0, 2.0])


def test_sample_carries_readings():
    model = jfdi.load_model("dc_motor")
    x = [jnp.asarray(1.0), jnp.asarray(2.0), jnp.asarray(3.0)]
    u = [jnp.asarray(12.0), jnp.asarray(10.0)]
    s = nominal_sample(model, model.params, 0.0, x, [], u)
    assert s.readings == [] and s.u_dot == []
    s = nominal_sample(model, model.params, 0.0, [], [], u, readings=[x[0]], u_dot=u)
    assert s.readings == [x[0]] and s.xdot == [] and np.isnan(s.p_diss)


def test_simulate_columns_and_printout(tmp_path, capsys):
    from jfdi._cli import main

    out = tmp_path / "s.csv"
    args = ["--t-end", "0.5", "--dt", "0.01", "--fault", "b=1.0@0.2", "--out", str(out)]
    assert main(["simulate", "dc_motor_sensed", *args]) == 0
    printed = capsys.readouterr().out
    assert "measured: the detectors ia, ie, w" in printed and "alarm at" in printed
    header = out.read_text().splitlines()[0].split(",")
    states = ["phi_a", "p", "phi_e"]
    assert header == [
        "t",
        "ia",
        "ie",
        "w",
        "u_Va",
        "u_Ve",
        "R_d",
        *(f"r_{s}" for s in states),
        *(f"arr_{a}" for a in ("ia", "ie", "w", "ia+w", "ia+ie+w")),
        *(f"x_true_{s}" for s in states),
    ]
    out2 = tmp_path / "t.csv"
    args = ["--t-end", "0.5", "--dt", "0.01", "--noise", "1e-3", "--out", str(out2)]
    assert main(["simulate", "three_tank_sensed", *args]) == 0
    printed = capsys.readouterr().out
    assert "unavailable" in printed and "do not determine the state V2" in printed
    assert "alarm" not in printed
    header = out2.read_text().splitlines()[0].split(",")
    arrs = [c for c in header if c.startswith("arr_")]
    assert header == ["t", "h1", "h3", "u_Q", *arrs, "x_true_V1", "x_true_V2", "x_true_V3"]
    assert len(arrs) == 5
