"""The validation layer's single values (jfdi._validate) and the TOML writer (jfdi._io):
numbers, counts, booleans, names, state names, choices and fault specs; every refusal an
``Invalid`` naming the rule.

References: the rules as documented (a boolean is no number, a float no count, magnitudes
bounded by 1e±150, names matching ``[A-Za-z_][A-Za-z0-9_.]*``, reserved state names), and the
exact error text for a choice.
"""

from __future__ import annotations

import math

import pytest

from jfdi import _validate as V
from jfdi._io import to_toml


@pytest.mark.parametrize("bad", [True, False, "1", None, [1.0], float("nan"), float("inf")])
def test_number_refuses_non_numbers(bad):
    with pytest.raises(V.Invalid):
        V.number(bad)


@pytest.mark.parametrize("bad", [1.0, 1.5, True, "3", None, float("inf")])
def test_a_count_is_an_integer(bad):
    with pytest.raises(V.Invalid, match="integer"):
        V.integer(bad)


@pytest.mark.parametrize("bad", [0, 1, "false", "true", None, 0.0])
def test_boolean_is_true_or_false(bad):
    with pytest.raises(V.Invalid, match="true or false"):
        V.boolean(bad)


def test_numbers_are_bounded():
    assert V.number(1e150) == 1e150
    for bad in (1e151, -1e300, 1e300):
        with pytest.raises(V.Invalid, match="at most 1e\\+150"):
            V.number(bad)
    assert V.number(1e-300) == 1e-300  # tiny is fine unless it is a divisor
    with pytest.raises(V.Invalid, match="at least 1e-150"):
        V.number(1e-300, tiny=True)


def test_integers_keep_their_type():
    assert V.integer(3) == 3 and type(V.integer(3)) is int
    assert type(V.number(3)) is float


@pytest.mark.parametrize("good", ["R1", "_x", "a.b", "Ra", "x_2.y"])
def test_names_rule_accepts(good):
    assert V.name(good) == good


@pytest.mark.parametrize("bad", ["R 2", "Ω1", "", "R|a", "1a", "a-b", "a=b", 5, None])
def test_names_rule_refuses(bad):
    with pytest.raises(V.Invalid, match=r"\[A-Za-z_\]"):
        V.name(bad)


@pytest.mark.parametrize("bad", ["t", "R_d", "r_x", "x_H_p", "x_true_p", "u_V", "y_V"])
def test_reserved_state_names(bad):
    with pytest.raises(V.Invalid, match="reserved"):
        V.state_name(bad)
    assert V.state_name("x_H") == "x_H" and V.state_name("tt") == "tt"


def test_choice_names_the_allowed_values():
    with pytest.raises(V.Invalid) as info:
        V.choice("measurd", ("measured", "parallel"))
    assert str(info.value) == "must be one of measured, parallel (got 'measurd')"


def test_fault_spec():
    assert V.fault_spec("b=1.0@3.5") == ("b", 1.0, 3.5, None)
    assert V.fault_spec(" Ra = 1.5@0.5:1.5 ") == ("Ra", 1.5, 0.5, 1.5)
    for bad in ("R|a=1@0.5", "R 2=1@0.5", "Ω1=1@0.5", "=1@0.5", "b=x@1", "b=1@nan", "b=1e300@1"):
        with pytest.raises(V.Invalid):
            V.fault_spec(bad)


# -- TOML writing ------------------------------------------------------------------------------


def test_to_toml_refuses_non_finite():
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="non-finite"):
            to_toml({"detector": {"threshold": bad}})
        with pytest.raises(ValueError, match="non-finite"):
            to_toml({"sigma": [0.0, bad]})
