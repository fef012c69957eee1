"""Fault signatures and isolation tables (jfdi._bondgraph.signatures): the paper's Table I for
the DC motor, the structural signatures against the numeric (autodiff) ones on every built-in
model, and the models where the paper's literal rule differs from the dynamics.

References: Table I of the paper; ``numeric_signatures`` (which parameters' derivatives move
which states, by autodiff at random points) as an independent computation of the structural
table; hand-derived state equations of the three-tank system.
"""

from __future__ import annotations

import jax.numpy as jnp
from helpers import random_points, tree_allclose

import jfdi

# -- the paper's DC motor ----------------------------------------------------------------------


def test_dc_motor_reproduces_table_I():
    table = jfdi.isolation_table(jfdi.load_model("dc_motor"))
    assert table.signatures == {
        "Ra": {"phi_a"},
        "Re": {"phi_e"},
        "b": {"p"},
        "La": {"p", "phi_a"},
        "J": {"p", "phi_a"},
        "Le": {"phi_e"},
        "k": {"phi_a", "p"},
    }
    assert set(table.classes) == {
        frozenset({"J", "La", "k"}),
        frozenset({"Le", "Re"}),
        frozenset({"Ra"}),
        frozenset({"b"}),
    }
    assert len(table.classes) == 4
    assert table.numeric == table.signatures
    assert table.literal_differences() == {}
    assert table.class_of({"p", "phi_a"}) == {"J", "La", "k"}
    assert table.class_of({"p", "phi_e"}) is None
    assert table.class_of(set()) is None
    assert table.class_of_parameter("Re") == {"Le", "Re"}


# -- every built-in model: structural = numeric ------------------------------------------------


def test_builtin_structural_equals_numeric(builtin):
    structural = builtin.structural_signatures()
    assert structural is not None
    assert set(structural) == set(builtin.params)
    assert structural == jfdi.numeric_signatures(builtin)
    assert structural == jfdi.numeric_signatures(builtin, n_samples=3, seed=7)
    table = jfdi.isolation_table(builtin)
    assert table.signatures == structural
    # Classes partition the parameters by signature.
    assert sorted(p for c in table.classes for p in c) == sorted(builtin.params)
    for c in table.classes:
        assert len({table.signatures[p] for p in c}) == 1
    assert len({table.signatures[next(iter(c))] for c in table.classes}) == len(table.classes)


# -- where the paper's literal rule differs ----------------------------------------------------


def test_three_tank_pipe_between_tanks():
    model = jfdi.load_model("three_tank")
    table = jfdi.isolation_table(model)
    assert table.signatures["R12"] == {"V1", "V2"}
    assert table.signatures["R23"] == {"V2", "V3"}
    assert table.signatures["Rout"] == {"V3"}
    literal = jfdi.literal_signatures(model.graph)
    assert literal["R12"] == frozenset()
    assert table.literal == literal
    diff = table.literal_differences()
    assert diff and "R12" in diff
    assert diff["R12"] == (frozenset(), frozenset({"V1", "V2"}))
    assert "Rout" not in diff
    # Ground truth: V̇1 = Q − (V1/C1 − V2/C2)/R12, ...
    P = {k: float(v) for k, v in model.params.items()}
    x, u = random_points(model, 1)
    h1, h2, h3 = (float(x[i]) / P[c] for i, c in enumerate(["C1", "C2", "C3"]))
    q12, q23, qout = (h1 - h2) / P["R12"], (h2 - h3) / P["R23"], h3 / P["Rout"]
    expected = [float(u[0]) - q12, q12 - q23, q23 - qout]
    assert tree_allclose(model.vector_field(x, u), jnp.asarray(expected))
    assert "R12" in table.format()


def test_two_mass_spring_does_not_touch_its_own_state():
    model = jfdi.load_model("two_mass")
    table = jfdi.isolation_table(model)
    sig = table.signatures
    assert "x12" not in sig["k12"]
    assert sig["k12"] == {"p1", "p2"}
    assert jfdi.numeric_signatures(model)["k12"] == sig["k12"]
    # ... while the rule says a C touches its own state.
    assert "x12" in table.literal["k12"]
    assert "k12" in table.literal_differences()


def test_rlc_signatures():
    sig = jfdi.isolation_table(jfdi.load_model("rlc")).signatures
    assert sig == {"R1": {"p_L"}, "L1": {"p_L", "q_C"}, "C1": {"p_L"}}


def test_a_models_table_is_kept_per_graph_and_parameter_values():
    """The table a run asks for several times is built once per bond-graph model and
    parameter values: a model loaded again gets the same table, one with another value its
    own (equal to a table built afresh), and a model written in Python is not kept."""
    import equinox as eqx

    from jfdi._bondgraph import signatures

    motor = jfdi.load_model("dc_motor")
    table = jfdi.isolation_table(motor)
    assert jfdi.isolation_table(jfdi.load_model("dc_motor")) is table
    heavy = eqx.tree_at(lambda m: m.params["J"], motor, motor.params["J"] * 1e6)
    other = jfdi.isolation_table(heavy)
    assert other is not table and other.signatures == table.signatures
    key = signatures._table_key(heavy, 5, 0)
    assert key is not None and key != signatures._table_key(motor, 5, 0)
    single = eqx.tree_at(lambda m: m.x0, motor, motor.x0.astype(jnp.float32))
    assert signatures._table_key(single, 5, 0) != signatures._table_key(motor, 5, 0)
    signatures._TABLES.pop(key)
    assert jfdi.isolation_table(heavy) == other  # afresh: the same table
    assert signatures._table_key(_python_model(), 5, 0) is None


def _python_model():
    from test_model_hand_written import Pendulum  # a model written in Python

    return Pendulum()
