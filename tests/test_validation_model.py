"""Validation of model files and the builder (jfdi._bondgraph.graph on jfdi._validate): element
names, reserved state names, element values and signals, top-level keys; every refusal one
``ModelError`` line starting with the file and naming the element.

Reference: the expected words per case, on a small valid motor model changed in one place.
"""

from __future__ import annotations

import tomllib

import pytest
import tomli_w
from helpers import motorette

import jfdi


def motor(**elements):
    """The small valid model of the bad-model cases, named ``m``, with ``elements`` changed."""
    return {**motorette(**elements), "name": "m"}


def renamed(old: str, new: str) -> dict:
    data = motor()
    data["elements"] = {(new if k == old else k): v for k, v in data["elements"].items()}
    data["bonds"] = [[new if e == old else e for e in b] for b in data["bonds"]]
    return data


def model_error(data) -> str:
    text = tomli_w.dumps(data)
    with pytest.raises(jfdi.ModelError) as info:
        jfdi.BondGraph.from_dict(tomllib.loads(text), source="m.toml").to_model()
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("m.toml: "), msg
    return msg


@pytest.mark.parametrize("bad", ["R 2", "Ω1", "", "R|a", "2R"])
def test_element_names_rule(bad):
    msg = model_error(renamed("R1", bad))
    assert f"element {bad!r}" in msg


def test_element_names_rule_in_the_builder():
    with pytest.raises(jfdi.ModelError, match="element 'R 2'"):
        jfdi.BondGraph("b").add("R 2", "R", 1.0)


def test_junction_names_are_free():
    model = jfdi.BondGraph.from_dict(renamed("s", "1a")).to_model()
    assert model.parameter_names  # compiles


@pytest.mark.parametrize("state", ["t", "R_d", "r_x", "x_H_p", "x_true_p", "u_V", "y_V"])
def test_reserved_state_names_in_models(state):
    msg = model_error(motor(L1={"type": "I", "value": 0.5, "state": state}))
    assert "element 'L1'" in msg and "reserved" in msg


def test_element_name_that_is_a_reserved_state():
    data = renamed("L1", "t")
    del data["elements"]["t"]["state"]
    msg = model_error(data)
    assert "element 't'" in msg and "give 'state'" in msg


@pytest.mark.parametrize(
    "element, spec, words",
    [
        ("R1", {"type": "R", "value": True}, ["value", "finite number"]),
        ("R1", {"type": "R", "value": 1e300}, ["value", "1e+150"]),
        ("R1", {"type": "R", "value": 1e-300}, ["value", "1e-150"]),
        ("L1", {"type": "I", "value": 0.5, "state": "p", "initial": 1e300}, ["initial"]),
        ("L1", {"type": "I", "value": 0.5, "state": "p", "initial": True}, ["initial"]),
        ("V", {"type": "Se", "value": 1e300}, ["value"]),
        ("V", {"type": "Se", "value": True}, ["value"]),
        ("V", {"type": "Se", "value": 1.0, "signal": "triangle"}, ["one of constant"]),
        ("V", {"type": "Se", "value": 1.0, "signal": "sine", "amplitude": 1.0}, ["frequency"]),
        ("V", {"type": "Se", "value": 1.0, "signal": "step", "at": -1.0}, ["at"]),
        ("R1", {"type": "R", "value": 1.0, "colour": "red"}, ["unknown key 'colour'"]),
        ("L1", {"type": "I", "value": 0.5, "state": 5}, ["state"]),
    ],
)
def test_bad_element_values(element, spec, words):
    msg = model_error(motor(**{element: spec}))
    assert f"element {element!r}" in msg
    for w in words:
        assert w in msg, msg


def test_bad_top_level():
    assert "unknown key 'nmae'" in model_error({**motor(), "nmae": "x"})
    assert "name:" in model_error({**motor(), "name": 5})
    assert "description:" in model_error({**motor(), "description": 5})
