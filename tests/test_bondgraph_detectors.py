"""Detectors in model files (jfdi._bondgraph: De/Df elements, the power graph, the readings
and the states rebuilt from them): parsing, every refusal as one ``ModelError`` line naming
the file, the element and the field, and what a detector reads.

References: the model without its detectors (same program, same dynamics); the junction's
variables by hand (i_a = φ_a/L_a, ω = p/J, p = q/C) with the parameters passed; a derivative
detector against the closed-form rate of change of its flow.
"""

from __future__ import annotations

import json
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tomli_w
from helpers import motorette, run_cli, to_toml

import jfdi
from jfdi._bondgraph.elements import DETECTORS, ELEMENT_TYPES, KEYS


def sensed(**detectors):
    """The small motor model (Se → 1 ← I, R; junction ``s``) with detectors ``name=spec``
    bonded from ``s`` (a spec may carry ``bond``: the pair to use instead)."""
    data = motorette()
    data["name"] = "m"
    for name, spec in detectors.items():
        spec = dict(spec)
        data["bonds"].append(spec.pop("bond", ["s", name]))
        data["elements"][name] = spec
    return data


def model_error(data) -> str:
    with pytest.raises(jfdi.ModelError) as info:
        jfdi.BondGraph.from_dict(tomllib.loads(tomli_w.dumps(data)), source="m.toml").to_model()
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("m.toml: "), msg
    return msg


def test_vocabulary():
    assert DETECTORS == ("De", "Df") and set(DETECTORS) <= set(ELEMENT_TYPES)
    assert KEYS["De"] == KEYS["Df"] == {"type", "noise", "derivative"}


def test_parse_either_direction_and_fields():
    data = sensed(
        i={"type": "Df"}, a={"type": "Df", "noise": 2, "derivative": True, "bond": ["a", "s"]}
    )
    bg = jfdi.BondGraph.from_dict(data, source="m.toml")
    assert list(bg.detectors) == ["a", "i"]
    assert bg.detectors["a"].noise == 2.0 and bg.detectors["a"].derivative is True
    assert bg.detectors["i"].noise == 1.0 and bg.detectors["i"].derivative is False
    assert bg.detector_site("a") == bg.detector_site("i") == ("s", "flow")
    pg = bg.power_graph()
    assert pg.name == bg.name and pg.source == bg.source and not pg.detectors
    assert [(b.index, b.source, b.target) for b in pg.bonds] == [
        (0, "V", "s"),
        (1, "s", "R1"),
        (2, "s", "L1"),
    ]
    model = bg.to_model()
    assert model.graph == bg  # the whole graph, detectors included
    assert model.detector_names == ("a", "i") and model.detector_noise == (2.0, 1.0)
    assert model.reconstructable == (True,)  # by ``i``; a derivative detector does not count
    plain = jfdi.BondGraph.from_dict(motorette()).to_model()
    assert model.program == plain.program and plain.detector_names == ()
    assert plain.reconstructable == (False,)


def test_builder():
    bg = jfdi.BondGraph("b").add("V", "Se", 1.0).add("s", "1").add("L1", "I", 0.5)
    bg.add("i", "Df", noise=0.5).bond("V", "s").bond("s", "L1").bond("i", "s")
    model = bg.to_model()
    assert model.detector_names == ("i",) and model.detector_noise == (0.5,)


def test_detector_on_a_1_junction_with_one_power_bond():
    """A junction's bond count is of power bonds: a detector does not make up for one."""
    data = motorette(L1=None)
    data["bonds"] = [["V", "s"], ["s", "R1"], ["s", "i"]]
    data["elements"]["i"] = {"type": "Df"}
    data["elements"]["t"] = {"type": "1"}
    data["elements"]["L1"] = {"type": "I", "value": 0.5}
    data["bonds"] += [["s", "t"], ["t", "L1"], ["t", "j"]]
    data["elements"]["j"] = {"type": "Df"}
    data["name"] = "m"
    model_ok = jfdi.BondGraph.from_dict(data).to_model()
    assert model_ok.detector_names == ("i", "j")
    data["bonds"].remove(["t", "L1"])
    data["bonds"].append(["s", "L1"])
    msg = model_error(data)
    assert "element 't'" in msg and "not counting detectors" in msg


@pytest.mark.parametrize(
    "spec, words",
    [
        ({"type": "De"}, ["element 'd'", "type:", "0-junction", "'s', a 1-junction"]),
        ({"type": "Df", "bond": ["L1", "d"]}, ["element 'd'", "type:", "'L1'", "of type I"]),
        ({"type": "Df", "bond": ["R1", "d"]}, ["element 'd'", "type:", "'R1'"]),
        ({"type": "Df", "noise": -1.0}, ["element 'd'", "noise:", ">= 0"]),
        ({"type": "Df", "noise": True}, ["element 'd'", "noise:", "finite number"]),
        ({"type": "Df", "noise": float("nan")}, ["element 'd'", "noise:", "finite"]),
        ({"type": "Df", "noise": float("inf")}, ["element 'd'", "noise:", "finite"]),
        ({"type": "Df", "noise": "1"}, ["element 'd'", "noise:", "finite number"]),
        ({"type": "Df", "derivative": 1}, ["element 'd'", "derivative:", "true or false"]),
        ({"type": "Df", "derivative": "true"}, ["element 'd'", "derivative:", "true or false"]),
        ({"type": "Df", "value": 1.0}, ["element 'd'", "unknown key 'value'", "derivative"]),
        ({"type": "De", "state": "x"}, ["element 'd'", "unknown key 'state'"]),
    ],
)
def test_refusals(spec, words):
    msg = model_error(sensed(d=spec))
    for w in words:
        assert w in msg, msg


def test_refusals_of_bonds():
    data = sensed(d={"type": "Df"})
    data["bonds"].append(["d", "s"])  # two bonds
    msg = model_error(data)
    assert "element 'd'" in msg and "bonds:" in msg and "(has 2)" in msg
    data = sensed(d={"type": "Df"})
    data["bonds"].remove(["s", "d"])  # none: also disconnected, the detector speaks first
    msg = model_error(data)
    assert "element 'd'" in msg and "bonds:" in msg and "(has 0)" in msg
    data = sensed(d={"type": "Df"}, e={"type": "De", "bond": ["d", "e"]})
    msg = model_error(data)
    assert "bonds:" in msg or "type:" in msg


def test_effort_detector_on_a_1_junction_names_the_fix():
    msg = model_error(sensed(d={"type": "De"}))
    assert "a Df measures a 1-junction's flow" in msg


@pytest.mark.parametrize("bad", ["t", "R_d", "u_V", "x_true_p", "r_a"])
def test_detector_names_are_not_columns(bad):
    msg = model_error(sensed(**{bad: {"type": "Df"}}))
    assert f"element {bad!r}" in msg and "reserved" in msg and "detector name" in msg


def test_cli_refusal_is_one_line(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(to_toml(sensed(d={"type": "De"})), "utf-8")
    r = run_cli("table", str(path))
    assert r.returncode == 2 and r.stdout == ""
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert str(path) in r.stderr and "element 'd'" in r.stderr and "type:" in r.stderr


def test_cli_table_of_a_sensed_model():
    """Its signature table is the power graph's (the lead adds the sensors' relations)."""
    r = run_cli("table", "dc_motor_sensed", "--json")
    assert r.returncode == 0, r.stderr
    table = jfdi.isolation_table(jfdi.load_model("dc_motor")).to_json()
    got = json.loads(r.stdout)
    assert got["signatures"] == table["signatures"] and got["classes"] == table["classes"]


# -- what detectors read ----------------------------------------------------------------------


def test_builtin_sensed_models():
    motor = jfdi.load_model("dc_motor_sensed")
    plain = jfdi.load_model("dc_motor")
    assert motor.detector_names == ("ia", "ie", "w")
    assert motor.program == plain.program and motor.state_names == plain.state_names
    assert motor.reconstructable == (True, True, True)
    assert motor.graph.detector_site("ia") == ("1a", "flow")
    assert motor.graph.detector_site("w") == ("1m", "flow")
    tanks = jfdi.load_model("three_tank_sensed")
    assert tanks.detector_names == ("h1", "h3")
    assert tanks.state_names == ("V1", "V2", "V3") and tanks.reconstructable == (True, False, True)
    assert tanks.graph.detector_site("h1") == ("t1", "effort")
    assert tanks.program == jfdi.load_model("three_tank").program


def test_readings_by_hand_with_the_parameters_passed():
    motor = jfdi.load_model("dc_motor_sensed")
    x = [jnp.asarray([1.0, -2.0]), jnp.asarray([3.0, 0.5]), jnp.asarray([5.0, 4.0])]
    theta = dict(motor.params, La=jnp.asarray(0.8), J=jnp.asarray(0.25))  # a plant's values
    ia, ie, w = (np.asarray(v) for v in motor.detector_lanes(x, None, theta))
    np.testing.assert_allclose(ia, np.asarray(x[0]) / 0.8, rtol=1e-15)
    np.testing.assert_allclose(w, np.asarray(x[1]) / 0.25, rtol=1e-15)
    np.testing.assert_allclose(ie, np.asarray(x[2]) / 5.0, rtol=1e-15)
    # Rebuilt with the nominal values: φ_a = La_nom·i_a is not the plant's φ_a.
    back = motor.reconstruct_lanes(motor.detector_lanes(x, None, theta))
    np.testing.assert_allclose(back[0], 0.5 * np.asarray(x[0]) / 0.8, rtol=1e-15)
    np.testing.assert_allclose(back[2], x[2], rtol=1e-15)
    assert motor.detector_variable("ia") == motor.detector_vars[0]
    tanks = jfdi.load_model("three_tank_sensed")
    v = [jnp.asarray(1.0), jnp.asarray(2.0), jnp.asarray(3.0)]
    h1, h3 = tanks.detector_lanes(v, None)
    assert float(h1) == 1.0 / 2.0 and float(h3) == 3.0 / 1.0  # p = V/C
    rebuilt = tanks.reconstruct_lanes([h1, h3])
    assert rebuilt[1] is None and float(rebuilt[0]) == 1.0 and float(rebuilt[2]) == 3.0


def mass(force):
    """A mass m on a damper b pushed by a sine force: ṗ = F(t) − b·p/m."""
    bg = jfdi.BondGraph("mass")
    bg.add("F", "Se", signal="sine", value=force, amplitude=0.5, frequency=1.5)
    bg.add("s", "1").add("m", "I", 2.0, state="p").add("b", "R", 0.3)
    bg.add("v", "Df").add("a", "Df", derivative=True)
    for pair in (("F", "s"), ("s", "m"), ("s", "b"), ("s", "v"), ("a", "s")):
        bg.bond(*pair)
    return bg.to_model()


def test_derivative_detector_is_the_flows_rate_of_change():
    model = mass(1.0)
    assert model.detector_names == ("a", "v") and model.reconstructable == (True,)
    t = jnp.asarray(0.3)
    p = jnp.asarray([0.7, -1.1])
    u = list(model.inputs(t))
    du = model.input_rates(t)
    w = 2 * np.pi * 1.5
    np.testing.assert_allclose(du[0], 0.5 * w * np.cos(w * 0.3), rtol=1e-14)
    a, v = model.detector_lanes([p], u, None, du)
    m, b = 2.0, 0.3
    force = 1.0 + 0.5 * np.sin(w * 0.3)
    pdot = force - b * np.asarray(p) / m
    np.testing.assert_allclose(v, np.asarray(p) / m, rtol=1e-15)
    np.testing.assert_allclose(a, pdot / m, rtol=1e-14)  # v̇ = ṗ/m (no u in v: u̇ drops out)
    # And a finite difference of v along the trajectory.
    f = jax.jit(lambda x, t: model.detector_lanes([x], list(model.inputs(t)))[1])
    h = 1e-6
    dx = model.vector_field(p[None], jnp.stack([jnp.broadcast_to(u[0], p.shape)]))[0]
    fd = (f(p + h * dx, t + h) - f(p - h * dx, t - h)) / (2 * h)
    np.testing.assert_allclose(a, fd, rtol=1e-7)


def test_derivative_of_an_input_driven_flow():
    """A flow source's flow: its detector's rate is the source's u̇ (∂v/∂u·u̇)."""
    bg = jfdi.BondGraph("q")
    bg.add("Q", "Sf", signal="sine", value=0.0, amplitude=2.0, frequency=0.5)
    bg.add("s", "1").add("k", "C", 4.0, state="x").add("a", "Df", derivative=True)
    for pair in (("Q", "s"), ("s", "k"), ("s", "a")):
        bg.bond(*pair)
    model = bg.to_model()
    t = jnp.asarray(0.2)
    (a,) = model.detector_lanes(
        [jnp.asarray(1.0)], list(model.inputs(t)), None, model.input_rates(t)
    )
    w = 2 * np.pi * 0.5
    np.testing.assert_allclose(a, 2.0 * w * np.cos(w * 0.2), rtol=1e-14)
    assert model.reconstructable == (False,)  # a C on a 1-junction: its effort is not read
