"""The model file format and the Python builder (jfdi._bondgraph.graph): initial states,
state names and source signals read from a file, and every bad model refused by the builder
and by ``BondGraph.from_dict`` with one ``ModelError`` line naming the element.

References: the signal formulas (step, sine) evaluated with numpy, the power balance, and the
expected error words per bad case (``helpers.BAD_MODELS``, also read by the ``jfdi table``
CLI tests).
"""

from __future__ import annotations

import tomllib

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    BAD_MODELS,
    build_model,
    check_power_balance,
    random_points,
    to_toml,
    tree_allclose,
)

import jfdi


def test_model_file_initial_states_and_signals(tmp_path):
    """``initial`` gives x0; ``state`` defaults to the element's name; source signals."""
    data = {
        "name": "signals",
        "description": "two sources",
        "bonds": [["V", "s"], ["s", "L1"], ["s", "z"], ["F", "z"], ["z", "C1"], ["z", "R1"]],
        "elements": {
            "V": {"type": "Se", "signal": "step", "before": -1.0, "value": 2.0, "at": 0.5},
            "F": {
                "type": "Sf",
                "signal": "sine",
                "value": 0.5,
                "amplitude": 2.0,
                "frequency": 0.25,
                "phase": 0.3,
            },
            "s": {"type": "1"},
            "z": {"type": "0"},
            "L1": {"type": "I", "value": 0.5, "state": "p", "initial": 1.5},
            "C1": {"type": "C", "value": 2.0, "initial": -0.25},
            "R1": {"type": "R", "value": 3.0},
        },
    }
    path = tmp_path / "signals.toml"
    path.write_text(to_toml(data), "utf-8")
    model = jfdi.load_model(str(path))
    assert model.name == "signals" and model.description == "two sources"
    assert model.state_names == ("p", "C1")
    assert model.input_names == ("V", "F")
    assert tree_allclose(model.x0, jnp.asarray([1.5, -0.25]))
    for t in [0.0, 0.25, 0.5, 1.7]:
        step = 2.0 if t >= 0.5 else -1.0
        sine = 0.5 + 2.0 * np.sin(2 * np.pi * 0.25 * t + 0.3)
        assert tree_allclose(model.inputs(jnp.asarray(t)), jnp.asarray([step, sine]))
    check_power_balance(model, *random_points(model, 0))


# -- bad input through the builder --------------------------------------------------------------


@pytest.mark.parametrize("case", [c for c, v in BAD_MODELS.items() if isinstance(v[0], dict)])
def test_bad_input_builder(case):
    data, element, words = BAD_MODELS[case]
    with pytest.raises(jfdi.ModelError) as info:
        build_model(data)
    assert isinstance(info.value, ValueError)
    assert isinstance(info.value, jfdi.JfdiInputError)
    msg = str(info.value)
    assert "\n" not in msg
    if element is not None:
        assert repr(element) in msg
    for w in words:
        assert w in msg
    # And through from_dict (the file format without a file).
    with pytest.raises(jfdi.ModelError):
        jfdi.BondGraph.from_dict(tomllib.loads(to_toml(data)), source="<dict>").to_model()


def test_derivative_causality_is_a_causality_error():
    with pytest.raises(jfdi.CausalityError, match="derivative causality"):
        build_model(BAD_MODELS["derivative_causality"][0])


def test_derivative_causality_names_both_storages():
    with pytest.raises(jfdi.CausalityError) as info:
        build_model(BAD_MODELS["derivative_causality"][0])
    assert "'I1'" in str(info.value) and "'I2'" in str(info.value)


def test_bad_input_missing_file_and_builtin():
    with pytest.raises(jfdi.ModelError, match="no such model file"):
        jfdi.load_model("/nonexistent/dir/model.toml")
    with pytest.raises(jfdi.ModelError, match="no such model file or built-in"):
        jfdi.load_model("no_such_builtin")


def test_bad_input_builder_add_errors():
    bg = jfdi.BondGraph("b").add("s", "1")
    with pytest.raises(jfdi.ModelError, match="defined twice"):
        bg.add("s", "0")
    with pytest.raises(jfdi.ModelError, match="unknown key 'state'"):
        bg.add("R1", "R", 1.0, state="x")
    with pytest.raises(jfdi.ModelError, match="nonzero"):
        bg.add("T", "TF", 0.0)
    with pytest.raises(jfdi.ModelError, match="identifier"):
        bg.add("L", "I", 1.0, state="not a name")
